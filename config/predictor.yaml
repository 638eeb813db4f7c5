# Parameters of the driving_intention predictor node (ros2 run driving_intention predictor
#   --ros-args --params-file config/predictor.yaml). Relative file names are looked up in config/.
# The node's built-in defaults are these same values (test/test_node.py checks it).
/**:
  ros__parameters:
    # model file (.npz); empty = the bundled default config/models/default.npz
    model_file: ""
    # lane map: a YAML/JSON lane map, a Lanelet2 map (.osm, with lanelet2_origin) or an Autoware map folder, absolute or relative to config/; empty = none: the node starts without a map and answers every vehicle STATUS_OFF_MAP until one arrives on vector_map_topic or lane_map_topic (one of them must then be set)
    lane_map_file: "lanes/us101_ngsim_12ft.yaml"
    # [latitude, longitude] of the UTM projection origin of a Lanelet2 lane_map_file (.osm); the map frame is that projection's local metric frame (docs/lanelet2.md); [0.0, 0.0] = not set, which an .osm map refuses; YAML/JSON maps ignore it
    lanelet2_origin: [0.0, 0.0]
    # tracked_vehicles (TrackedVehicleArray), tracked_objects (Autoware's autoware_perception_msgs/TrackedObjects) or odometry (nav_msgs/Odometry)
    input_type: "tracked_vehicles"
    # topic of the TrackedVehicleArray input (input_type tracked_objects: of the TrackedObjects input)
    input_topic: "tracked_vehicles"
    # topic of Odometry input (one vehicle per message, child_frame_id = id)
    odometry_topic: "v2v/odometry"
    # topic of the VehicleIntentionArray output
    output_topic: "vehicle_intentions"
    # input_type tracked_objects: topic of the autoware_perception_msgs/PredictedObjects output, one per input message with its header, every input object in order: a predicted vehicle gets a path per intention the lanes allow (confidence = its probability; the first pose the object's at the stamp), every other object one constant-velocity path of confidence 1
    predicted_objects_topic: "predicted_objects"
    # input_type tracked_objects: the objects predicted, by their most probable classification, as comma-separated ObjectClassification label names (unknown, car, truck, bus, trailer, motorcycle, bicycle, pedestrian, animal, hazard, over_drivable, under_drivable)
    vehicle_labels: "car,truck,bus,trailer,motorcycle"
    # std_msgs/String with a lane map (YAML/JSON; reliable, transient local, depth 1): each one, checked as at start-up, replaces the current map and restarts all windows; empty = no subscription (a lane_map_file alone is never replaced)
    lane_map_topic: ""
    # autoware_map_msgs/LaneletMapBin with Autoware's Lanelet2 map (Autoware: /map/vector_map; reliable, transient local, depth 1): each one, read in its header's frame (docs/lanelet2.md) and checked as at start-up, replaces the current map and restarts all windows; empty = no subscription
    vector_map_topic: ""
    # topic of the MarkerArray for RViz
    markers_topic: "vehicle_intentions/markers"
    # topic of the DiagnosticArray
    diagnostics_topic: "/diagnostics"
    # sensor_data (best effort, depth 5) or reliable (reliable, keep last depth)
    input_qos: "sensor_data"
    # history depth of the reliable input QoS
    input_qos_depth: 10
    # frame the input poses must be in (the lane map's frame)
    frame_id: "map"
    # window step [s] (the models are trained on 0.5)
    step_s: 0.5
    # window length T (the models are trained on 9)
    window_steps: 9
    # state smoothing window [s] (must match the model's training)
    smooth_s: 0.5
    # a vehicle unseen this long (by stamps) is dropped [s]
    stale_s: 2.0
    # covered window steps (the newest among them) needed before a vehicle is predicted
    min_covered_steps: 9
    # a window step between observations at most this far apart is interpolated; longer gaps are missing steps [s]
    max_gap_s: 1.0
    # the newest window step may lie this far after a vehicle's newest observation [s]
    max_extrapolation_s: 0.2
    # an observation older than its vehicle's newest by at most this is put in place; older ones are refused and counted [s]
    reorder_allowance_s: 0.5
    # window steps sit on multiples of this (a divisor of step_s); an answer's window ends at the multiple nearest to its cycle time [s]
    grid_s: 0.1
    # added to the class log-odds (left, right, keep) of the trained decision; all zeros = as trained
    log_prior: [0.0, 0.0, 0.0]
    # keep the previous intention unless another is more probable by this margin
    hysteresis: 0.0
    # at most this many vehicles of one message are predicted (tracked ones first); the others are answered as invalid input
    max_vehicles: 2000
    # vehicle length assumed for Odometry input [m]
    odometry_length: 4.5
    # vehicle width assumed for Odometry input [m]
    odometry_width: 1.8
    # Odometry input: cycles per second of stamp time; each answers every tracked vehicle
    output_rate_hz: 10.0
    # Odometry input: a cycle's time is the newest stamp seen minus this (messages may arrive this late and still be interpolated) [s]
    input_latency_s: 0.1
    # rclpy executor: single_threaded (SingleThreadedExecutor) or events (rclpy.experimental.EventsExecutor, C++ event queue)
    executor: "single_threaded"
    # cores of the thread that runs the prediction cycle, as taskset -c lists them (e.g. "1" or "2-3"); the node's other threads (the middleware's) move to the process's other cores (Linux); "" = not pinned
    cpu_affinity: ""
    # "i/n": answer only the vehicles whose id's CRC-32 is i modulo n, with every vehicle as surrounding context, so n predictors share one feed; "0/1" = all. With a model without surrounding-vehicle features (the default) a predictor takes in only its own vehicles: the others are checked, counted and tracked by theirs
    vehicle_partition: "0/1"
    # fill VehicleIntention.paths: a predicted path per intention the lane topology allows
    publish_paths: true
    # predicted paths reach this far ahead of the window end [s]
    path_horizon_s: 5.0
    # time between the poses of a predicted path [s]
    path_step_s: 0.5
    # publish the MarkerArray
    publish_markers: true
    # at most one MarkerArray per this much stamp time [s]
    marker_period_s: 0.5
    # one DiagnosticArray per this much stamp time [s]
    diagnostics_period_s: 1.0
    # the share of answered vehicles whose input lies outside the model's training ranges is counted over this much stamp time [s]
    ood_window_s: 10.0
    # a feature outside its training range for at least this share of the answers: a warning (once per feature and side) and diagnostics level WARN
    ood_warn_share: 0.2
    # ... once that window holds at least this many vehicle answers
    ood_min_answers: 50
