# Parameters of the closed-loop demonstration (ros2 launch vehicle_sysid closed_loop.launch.py).
# Units SI; pitch nose-up positive, depth positive down.
simulator:
  ros__parameters:
    rate_hz: 20.0
    truth_step: 0.005          # s: the truth's RK4 step, ten times finer than the identifier's model
    publish_clock: true
    real_time_factor: 1.0
    duration: 0.0              # run until stopped
    coefficients: 'true'       # the seed paper's eta_T
    pitch_noise: 0.0           # rad
    depth_noise: 0.0           # m
    elevator_limit: 0.349      # rad (20 degrees)
    wait_for_subscribers: 5    # pitch_depth: autopilot, identifier; elevator_applied: identifier; /clock: both
autopilot:
  ros__parameters:
    use_sim_time: true
    depth_change: 6.096        # m: the seed's 20-ft depth change
    excitation: '3-2-1-1'
    excitation_amplitude: 0.05 # rad
    excitation_unit: 0.5       # s
identifier:
  ros__parameters:
    use_sim_time: true
    elevator_topic: elevator_applied
    elevator_type: vehicle_sysid_msgs/msg/ElevatorCommand
    pitch_topic: pitch_depth
    pitch_type: vehicle_sysid_msgs/msg/PitchDepth
    depth_topic: pitch_depth
    depth_type: vehicle_sysid_msgs/msg/PitchDepth
    window: 5.0                # s
    step: 1.0                  # s between window ends
    min_samples: 20
    max_gap: 0.5               # s
    init: seed                 # the paper's eta0 for the first window, then warm start
    estimate_topic: coefficient_estimate
