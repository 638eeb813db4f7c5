# One predicted path of a vehicle: where it will be if it follows `intention` (VehicleIntention
# LEFT / RIGHT / KEEP), with that intention's probability. poses[k] is the predicted pose at
# window_end + (k + 1) * time_step, in the map frame (header.frame_id of the array), following the
# target lane's centre line at the vehicle's speed, with a smooth lateral transition for a change.
uint8 intention
float32 probability
builtin_interfaces/Duration time_step
geometry_msgs/Pose[] poses
