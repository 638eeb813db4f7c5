# Predicted lane-change intention of one tracked vehicle.

# Intention codes (field `intention`).
uint8 LEFT = 0
uint8 RIGHT = 1
uint8 KEEP = 2
uint8 UNKNOWN = 255

# Status codes (field `status`). Only STATUS_OK carries probabilities; all others have
# intention = UNKNOWN, probabilities = NaN and a human-readable `status_reason`.
uint8 STATUS_OK = 0
uint8 STATUS_INSUFFICIENT_HISTORY = 1   # fewer covered window steps than the node's min_covered_steps
uint8 STATUS_OFF_MAP = 2                # the vehicle is not on any lane of the lane map
uint8 STATUS_INVALID_INPUT = 3          # its latest observation was rejected (see status_reason)

string id
uint8 status
string status_reason

# Most likely intention (LEFT / RIGHT / KEEP), or UNKNOWN when status != STATUS_OK.
uint8 intention
# Posterior probabilities; they sum to 1 when status == STATUS_OK.
float32 probability_left
float32 probability_right
float32 probability_keep

# Log-likelihood of the window under each intention model (natural log), NaN when not scored.
float64 log_likelihood_left
float64 log_likelihood_right
float64 log_likelihood_keep

# The window: window_steps steps of step_s seconds ending at window_end (the grid time nearest to
# the answer's stamp). Each step's state is resampled from the vehicle's own observations. Of the
# steps, steps_observed had an observation at the step time (within 1 ms), steps_interpolated were
# interpolated between observations (or extrapolated, by at most max_extrapolation_s); the rest
# were not covered.
builtin_interfaces/Time window_end
uint8 window_steps
uint8 steps_observed
uint8 steps_interpolated

# Lane of the vehicle's reference point at window_end (lane map id; empty when off the map).
string lane_id

# --- since interface version 0.2.0 (fields only added) ---
# Expected time until the vehicle's centre crosses the lane line [s], from the models' evidence of
# how far ahead the change is; NaN when KEEP is the most likely intention or status != STATUS_OK.
float32 time_to_lane_change_s
# Predicted paths, one for each of LEFT / RIGHT / KEEP that the lane topology allows (a change needs
# a neighbour lane on that side), when status == STATUS_OK and the node's publish_paths is true;
# empty otherwise.
PredictedPath[] paths
