# The V2X model (config/models/v2x.npz; make v2x-model = driving-intention train-default --config
# config/train/v2x.yaml): the bundled default's recipe, trained only on windows re-observed as a GNSS-based
# V2X feed measures them (slowly drifting position error 0.5 / 1.0 / 1.5 m, 20 s correlation time, heading
# error 1-2 deg; estimation/error_model.py LEVELS). For a feed whose positions drift by a metre or more
# (V2V / V2I without RTK): model_file models/v2x.npz. On clean or tracker-grade positions the default is
# better (docs/noise/). See docs/noise/README.md.
name: v2x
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
decision_context_range: [0, 0.995]  # ... so it reads v only from the slowest real training speed up to
                                # their 99.5th percentile; a window with a speed outside (another road's
                                # traffic) is decided by the fallback on the HMM evidence alone (README)
decision_context_real: true     # the v-reading part learns from real windows only, the fallback from all
sim_hmm_share: 0                # the HMMs learn from real windows only (simulated: the fallback's)
decision_mlp: 3                 # + three small MLPs on the same features, averaged with the regression
decision_mlp_hidden: 64
decision_mlp_alpha: 0.1
lc_weight: 1.0
topology_mask: true
after_change_keep: true         # the windows just after a lane change are trained as keep: without them
                                # the models call a change back right after a change (README)
priors: empirical
seed: 0
noise_levels: [drift0.5, drift1.0, drift1.5]   # every window re-observed at each level (estimation/error_model.py)
clean_windows: false            # ... and only those: a drifting feed's windows are not clean ones
