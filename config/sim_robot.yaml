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
  servos:
    # joint: the physical joint the servo turns; mirrored: mounted turning the opposite way;
    # stops_deg: mechanical stops of the physical joint (a little beyond the software limits);
    # initial_deg: the physical joint angle at power-on.
    - {id: 1, joint: r_shoulder_pitch, mirrored: false, stops_deg: [-104.0, 104.0], initial_deg: 0.0}
    - {id: 2, joint: l_shoulder_pitch, mirrored: false, stops_deg: [-104.0, 104.0], initial_deg: 0.0}
    - {id: 3, joint: r_shoulder_roll, mirrored: false, stops_deg: [-94.0, 94.0], initial_deg: 0.0}
    - {id: 4, joint: l_shoulder_roll, mirrored: false, stops_deg: [-94.0, 94.0], initial_deg: 0.0}
    - {id: 5, joint: r_elbow, mirrored: false, stops_deg: [-94.0, 94.0], initial_deg: 0.0}
    - {id: 6, joint: l_elbow, mirrored: false, stops_deg: [-94.0, 94.0], initial_deg: 0.0}
