# The bundled portable predictor (make portable-model): the default without the speed v anywhere,
# for roads and simulators whose speed levels differ from NGSIM US-101 (the demo's SUMO traffic).
# See docs/quality.md.
name: portable
kind: continuous
feature_set: target.v2          # v, theta, d1, d2 + lateral speed vlat
columns: [theta, d1, d2, vlat]  # not the speed v: it does not transfer between roads (README)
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
lc_weight: 1.0
topology_mask: true
after_change_keep: true         # the windows just after a lane change are trained as keep: without them
                                # the models call a change back right after a change (issue 14, README)
priors: empirical
seed: 0
