# Robot description of the Bioloid humanoid (BHR): the servo bus as the driver sees it, the arm
# kinematics and the head camera. Shared by the driver, the simulated camera and perception.
#
# Joint angle convention: angle [rad] = direction * (ticks - 512) * (300 deg / 1023 ticks) + offset.
# direction is +1 when the joint angle grows with the servo's counter-clockwise (tick-increasing)
# rotation, -1 for a servo mounted mirrored. min/max are software limits in rad: the driver never
# puts a goal outside them on the wire.
robot:
  name: bioloid_bhr
  servo_model: AX-12A
  joints:
    - {name: r_shoulder_pitch, id: 1, offset: 0.0, direction: 1, min: -1.745, max: 1.745}
    - {name: l_shoulder_pitch, id: 2, offset: 0.0, direction: 1, min: -1.745, max: 1.745}
    - {name: r_shoulder_roll, id: 3, offset: 0.0, direction: 1, min: -1.571, max: 1.571}
    - {name: l_shoulder_roll, id: 4, offset: 0.0, direction: 1, min: -1.571, max: 1.571}
    - {name: r_elbow, id: 5, offset: 0.0, direction: 1, min: -1.571, max: 1.571}
    - {name: l_elbow, id: 6, offset: 0.0, direction: 1, min: -1.571, max: 1.571}

  # Arm geometry in the torso frame (x forward, y left, z up; metres). Each arm is a shoulder
  # pitch (about y), a shoulder roll (about x) and an elbow (about y), with the hand marker at
  # the end of the forearm. All joints at 0 put the arm straight down.
  arms:
    right: {shoulder: [0.0, -0.062, 0.0], joints: [r_shoulder_pitch, r_shoulder_roll, r_elbow]}
    left: {shoulder: [0.0, 0.062, 0.0], joints: [l_shoulder_pitch, l_shoulder_roll, l_elbow]}
  upper_arm_length: 0.068
  forearm_length: 0.074
  hand_marker_radius: 0.012

  # The USB head camera (640x480) as a pinhole: focal length in pixels, principal point,
  # its position in the torso frame and how far it is tilted down from horizontal.
  camera:
    width: 640
    height: 480
    fx: 554.0
    fy: 554.0
    cx: 320.0
    cy: 240.0
    position: [0.02, 0.0, 0.075]
    tilt_deg: 25.0
