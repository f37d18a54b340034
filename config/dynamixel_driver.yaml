# Parameters of the dynamixel_driver node (defaults; see README "Running on the real robot").
dynamixel_driver:
  ros__parameters:
    port: sim                   # /dev/ttyUSB0, socket://127.0.0.1:PORT, or sim (built-in simulated chain)
    baud: 1000000
    rate_hz: 50.0
    robot_description: ""       # "" = config/robot.yaml
    adapter_latency_s: 0.005    # ~0.002 with the FTDI latency timer at 1 ms
    reply_margin_s: 0.002
    offline_after: 10
    reping_period_s: 1.0
    overload_recovery_s: 0.5
    default_velocity: 0.0       # rad/s; 0 = the servo's maximum speed
    startup_ping_attempts: 3
    sim_config: ""              # port:=sim only; "" = config/sim_robot.yaml
    real_time_factor: 1.0       # port:=sim only
    publish_clock: false        # port:=sim only
    diagnostics_period_s: 1.0
