# Parameters of the explorer node (bhr_learning, stage 2): smooth random pose sequences on joint_commands,
# joint limits learned from the servo load at mechanical stops, written to <out>/limits.yaml.
explorer:
  ros__parameters:
    out: ""                     # run folder for limits.yaml; "" = $BHR_RUN_DIR, else the current directory
    limits_in: ""               # limits.yaml of an earlier run to start from; "" = robot.yaml's software limits
    robot_description: ""       # "" = config/robot.yaml
    poses: 30                   # random target poses (then back to the start pose)
    seed: 0
    control_period_s: 0.05      # commands every 50 ms (node clock: sim time under use_sim_time)
    max_speed: 1.5              # rad/s peak planned joint speed (AX-12A no-load: 6.18 rad/s)
    min_segment_s: 0.5          # shortest move between two poses
    dwell_s: 0.0                # rest at each pose
    interpolation: minimum_jerk # or cosine
    probe_limits: true          # the first 2 x joints poses each take one joint to one side of its limits
    load_threshold: 0.8         # |effort| (signed load fraction) that counts as pushing hard
    debounce_s: 0.06            # a push this long (not following the command) is a stop; spikes are shorter
    max_push_s: 0.2             # never push longer than this, stop or not (the sim's overload trip: 0.3 s)
    follow_tolerance: 0.035     # rad: the command must be this far beyond the joint for a stop
    still_tolerance: 0.0175     # rad: a joint at a stop moves less than this while pushed
    backoff_margin: 0.07        # rad (4 deg): back-off inside a found stop; later exploration keeps it
    settle_s: 0.5               # wait after the last pose before finishing
    stay_up: false              # true: stay up after the run instead of exiting with status 0
    start_timeout_s: 30.0       # wall seconds to wait for joint_states with every joint
