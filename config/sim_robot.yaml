# The simulated AX-12A chain: which servo drives which physical joint (the wiring), how it is
# mounted, where the mechanical stops are and what it does at power-on. Nothing in the driver or
# the learning code reads this file: it is the "real world" that they must discover.
sim:
  baud: 1000000
  # AX-12A characteristics (e-Manual): no-load speed at 12 V and the control-loop lag of the
  # simulated servo (first-order time constant in front of the speed limit).
  no_load_speed_rpm: 59.0
  tracking_time_constant_s: 0.03
  # How long a servo pushes a mechanical stop at maximum load before the overload alarm trips.
  overload_trip_s: 0.3
  # Imperfections of every servo (0 = none): the standard deviation of the Gaussian noise on each
  # reading of Present Position (ticks, rounded), and the dead band of the position loop (ticks): a
  # servo within this many ticks of its goal stops correcting and rests there, short of the goal.
  position_noise_ticks: 0.0
  dead_band_ticks: 0.0
  servos:
    # joint: the physical joint the servo turns; mirrored: mounted turning the opposite way;
    # stops_deg: the effective physical stops of the joint [low, high] in degrees, where its motion
    # really ends: either the servo bracket's end stop or the body itself getting in the way;
    # initial_deg: the physical joint angle at power-on.
    #
    # Where the body blocks (stage 2 learns these limits from the servo load):
    # - shoulder roll inwards (negative = adduction): the upper arm meets the torso's side plate and
    #   the chest servos at about -35..-40 deg, long before the servo's -90 deg software limit;
    # - elbow extension past straight (negative): the forearm's servo case meets the upper-arm
    #   bracket at about -50 deg.
    # Left and right differ by a few degrees, as two assembled arms do (bracket play, horn offsets),
    # so nothing may assume the body is symmetric. Every other side (shoulder pitch both ways,
    # shoulder roll outwards, elbow flexion) is free up to the servo bracket, 4 deg beyond the
    # software limits (robot.yaml), which the driver never commands past.
    # The driver tests command up to 0.8 rad (46 deg) either way and l_shoulder_roll to -0.3 rad
    # (-17 deg), l_elbow to -0.7 rad (-40 deg) and to its +90 deg limit: all inside these stops.
    - {id: 1, joint: r_shoulder_pitch, mirrored: false, stops_deg: [-104.0, 104.0], initial_deg: 0.0}
    - {id: 2, joint: l_shoulder_pitch, mirrored: false, stops_deg: [-104.0, 104.0], initial_deg: 0.0}
    - {id: 3, joint: r_shoulder_roll, mirrored: false, stops_deg: [-36.0, 94.0], initial_deg: 0.0}
    - {id: 4, joint: l_shoulder_roll, mirrored: false, stops_deg: [-39.0, 94.0], initial_deg: 0.0}
    - {id: 5, joint: r_elbow, mirrored: false, stops_deg: [-52.0, 94.0], initial_deg: 0.0}
    - {id: 6, joint: l_elbow, mirrored: false, stops_deg: [-48.0, 94.0], initial_deg: 0.0}
