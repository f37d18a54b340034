# A world: the simulated robot's physical truth, as an overlay on config/sim_robot.yaml.
#   bhr demo --world config/worlds/example.yaml     (or --world random:N for world N of the random draw)
# Every key is optional; what a world does not give stays as in config/sim_robot.yaml and config/robot.yaml.
# The robot description the driver and the learners see stays config/robot.yaml (the user's belief): only the
# simulator and the rendered camera see the world. bhr_ws.worlds reads this format; a run folder records its
# world in world/world.yaml (same format), next to the sim_robot.yaml and robot_build.yaml it made.
world:
  name: example                 # default: the file's name
  # Wiring, mounting and start pose, by servo id (the ids of config/sim_robot.yaml). joint: the physical joint
  # the servo turns; mirrored: mounted turning the opposite way; initial_deg: the joint's angle at power-on
  # (inside its stops); stops_deg: [low, high], where the joint's motion really ends. A servo wired to another
  # joint takes that joint's stops, start angle and mounting unless it gives its own; when the wiring changes,
  # give every servo whose joint changes (two servos cannot turn one joint).
  servos:
    1: {joint: l_shoulder_pitch, initial_deg: -8.0}
    2: {joint: r_shoulder_pitch, mirrored: true, initial_deg: 12.0}
    5: {initial_deg: 15.0}
    6: {initial_deg: -10.0, stops_deg: [-45.0, 94.0]}
  # Body build: segment lengths (m) and the head camera's mount (position in the torso frame, m; tilt down, deg).
  build:
    upper_arm_length: 0.071
    forearm_length: 0.070
    camera: {position: [0.023, 0.002, 0.072], tilt_deg: 28.0}
  # Servo imperfection, the same for every servo: Gaussian read noise of Present Position (standard deviation,
  # ticks) and the position loop's dead band (ticks short of the goal where a servo stops correcting).
  servo:
    position_noise_ticks: 0.5
    dead_band_ticks: 1.0
  # Camera imperfection (bhr_perception.render.Realism): sensor noise (grey levels), blur (px), per-frame
  # brightness flicker, a JPEG round trip (quality 1..100, 0 = off), and two scene distractors.
  camera:
    noise_sigma: 2.0
    blur_sigma: 0.5
    flicker: 0.03
    jpeg_quality: 85
    red_distractor: false
    moving_patches: 0
