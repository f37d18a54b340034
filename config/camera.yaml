# Parameters of the camera node (the head camera on camera/image_raw; see bhr_perception/camera_node.py).
camera:
  ros__parameters:
    source: sim                 # sim, a device index ('0') or path (/dev/video0), or a video file
    scene: crawl                # source:=sim only: crawl (stage 1) or sit (stages 2, 3)
    rate_hz: 30.0               # sim and device; a video file plays at its own rate
    loop: false                 # video file only: restart at the end instead of exiting (status 0)
    wait_subscribers: 0         # video file or sim: first frame once camera/image_raw has this many subscribers
    frame_id: head_camera
    joint_states_topic: sim/joint_states   # sim: ground-truth physical joint angles
    publish_truth: true         # sim: camera/sim/fixation (crawl), camera/sim/markers (sit)
    robot_description: ""       # "" = config/robot.yaml
    sim_config: ""              # sim: the power-on pose comes from it; "" = config/sim_robot.yaml
    # sim only: camera imperfections (all off by default)
    noise_sigma: 0.0            # grey levels
    blur_sigma: 0.0             # px
    flicker: 0.0                # gain in [1 - flicker, 1 + flicker] per frame
    jpeg_quality: 0             # 0 = off
    red_distractor: false
    moving_patches: 0
    seed: 0
