# The default predictor until issue 17 (the decision reads the speed v in every window; HMMs and decision
# on whatever data they are given). The bundled default is config/train/default.yaml: the same, with v read
# only within the real training speeds. The results made before issue 17 (docs/results/after_change/,
# docs/feeds/, docs/paths/, the sweep's default rows) are this file's. See docs/quality.md.
name: v_everywhere
kind: continuous
feature_set: target.v2          # v, theta, d1, d2 + lateral speed vlat
columns: [theta, d1, d2, vlat]  # the HMMs model the lateral motion only
states: 2
mixtures: 1
bands: [[0.0], [0.5], [1.0], [1.5], [2.0], [2.5], [3.0]]
min_band_windows: 12            # small data: neighbouring bands share one HMM
keep_max: 2500
n_iter: 20
tol: 0.001
var_floor: 0.01
decision: logistic
suffix_steps: [9, 3, 1]         # evidence of the whole window, its last 1.5 s and its last step
decision_C: auto                # chosen by grouped inner cross-validation
decision_context: [v]           # the decision also reads the speed at every step: the level of v is
                                # most of what is known 2-3 s ahead on NGSIM, but it is road-specific
                                # (README; config/train/portable.yaml leaves it out)
decision_mlp: 3                 # + three small MLPs on the same features, averaged with the regression
decision_mlp_hidden: 64
decision_mlp_alpha: 0.1
lc_weight: 1.0
topology_mask: true
after_change_keep: true         # the windows just after a lane change are trained as keep: without them
                                # the models call a change back right after a change (issue 14, README)
priors: empirical
seed: 0
