# Parameters of the babbler node (bhr_learning): stage 1 motor babbling on joint_commands, trial ids on
# babble/trial (-1 = a trial ended without another starting), babble/done once back at rest.
babbler:
  ros__parameters:
    design: study               # study (all joints one sinusoid, random signs) | independent (one frequency per joint)
    amplitude: 0.3              # rad: sinusoid amplitude d around the initial angles (reduced near limits / speed)
    trials: 20                  # the study: 20 trials x 100 steps every 0.125 s
    steps: 100
    period_s: 0.125             # T, node clock (sim time under use_sim_time)
    seed: 0                     # random signs (and the independent design's frequencies)
    start_delay_s: 1.0          # settle time between taking the initial pose and the first trial
    joints: [""]                # [""] = every joint of the robot description, by servo id
    robot_description: ""       # "" = config/robot.yaml (joint names and software limits)
    max_speed_fraction: 0.5     # joint speed limit as a fraction of the AX-12A no-load speed (59 rpm)
    command_velocity: true      # send velocity = step / period (smooth); false = servo maximum speed
    wait_subscribers: 0         # start once babble/trial has this many subscribers (1 = wait for the recorder)
    exit_when_done: true        # exit 0 after the return to rest; false = stay up
