# Parameters of the simulated AX-12A chain (executable `ax12_sim`, package bhr_driver).
# The physical truth it simulates (wiring, mounting, stops) is in sim_robot.yaml.
ax12_sim:
  ros__parameters:
    transport: pty            # 'pty' (prints / writes a device path) or 'tcp' (socket://127.0.0.1:PORT)
    tcp_port: 0               # 0 = an ephemeral port
    link: ""                  # symlink kept pointing at the pty slave, stable across ~/vanish; "" = none
    port_file: ""             # the client device path / URL is written here once serving; "" = none
    config: ""                # sim configuration; "" = sim_robot.yaml in the packaged config folder
    real_time_factor: 1.0     # simulated seconds per wall second (> 0)
    publish_clock: true       # publish /clock from the simulation clock (for use_sim_time nodes)
    clock_rate_hz: 100.0      # rate of /clock and sim/joint_states
    drop_rate: 0.0            # fraction of status packets dropped
    corrupt_rate: 0.0         # fraction of status packets corrupted (a byte flipped, or truncated)
    delay_rate: 0.0           # fraction of status packets delayed by delay_s
    delay_s: 0.0              # extra delay of those packets, seconds
    silent_ids: []            # servo ids that execute instructions but never answer; [] = none
    vanish_duration_s: 1.0    # how long ~/vanish removes the port, seconds
    seed: 0                   # seed of the fault injection
