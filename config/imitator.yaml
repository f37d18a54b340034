# Parameters of the imitator node (bhr_imitation, stage 3): BVH demonstrations retargeted into the robot's view,
# sent as joint_commands, the executed marker trajectory scored by DTW (the study's Table 3) into <out>.
imitator:
  ros__parameters:
    bvh_files: [""]             # BVH files to imitate; [""] = generate push, pull, lift-left, lift-right into <out>/demonstrations
    run_dir: ""                 # stage-2 outputs (ponnet_*, limit_points.yaml, limits.yaml); "" = $BHR_RUN_DIR, else cwd
    out: ""                     # dtw.csv, dtw.json, trajectory_<label>.csv, figure35-37.png; "" = run_dir
    scale: cm                   # metres per BVH unit, or m, cm, mm, inch, cmu (only the affine map sees it)
    seed: 0                     # seed of the generated demonstrations
    period_s: 0.125             # control period: one joint command per period (the study: 125 ms)
    settle_s: 1.0               # rest at each motion's first pose before it starts
    max_speed: 1.5              # rad/s peak joint speed of the approach to each first pose
    marker_tolerance_s: 0.1     # largest distance between a step and the camera frame sampled for it
    size_map: local             # human -> robot size: local (within the sizes seen near each x, y), range, or limit_points
    retarget_fit: workspace     # the map's 8 points: workspace (each hand's 5-95 % box corners) or limit_points (the study's extremes)
    smoothing: savgol           # of the human's trajectories before the map: savgol (quadratic, keeps a wave), moving_average or none
    smoothing_window: 5         # samples (odd) at the control period; 1 = none
    view_tilt_deg: 60.0         # the actor's view looks down at the hands like the robot's camera (0 = straight ahead)
    dtw_normalisation: common   # common (one scale for every pixel axis), zscore (per axis), minmax or none
    dtw_scope: pooled           # normalisation statistics pooled over all series, or per series
    refine_steps: 200           # refinement of PONNET's inverse through its forward model; 0 = the plain inverse
    size_weight: 0.1            # size error against x and y error in the refinement (1 = alike)
    seen_weight: 10.0           # keep each limb near poses where stage 2 saw the hands; 0 = off
    hidden_weight: 0.0          # keep each hand off poses stage 2's visibility model calls hidden; 0 = off (measured no gain)
    rehearse_lost_fraction: 0.5 # a hand lost for more of a motion than this: plan it again away from there, repeat; 1 = never
    rehearsal_rounds: 1         # rehearsals at most: 2 = a repeat still losing a hand is rehearsed again; 0 = never
    decouple_arms: true         # each hand's target moves only its own limb (body_schema.yaml, else the robot's arms)
    robot_description: ""       # "" = config/robot.yaml (arms; software limits when the run has no limits.yaml)
    start_timeout_s: 30.0       # wall seconds to wait for joint_states, markers and subscribers
    wait_subscribers: 1         # joint_commands subscribers (the driver) to wait for before moving
