# mpc_controller parameters for the laboratory (Qball-X4s, Motive, Gumstix; lab values). Per-run values
# (uav_id, scenario_file) come from <run>/params.yaml, given after this file. The lab runs on the system
# clock (no sim, no lockstep): ticks come from a ROS-time timer at the inner-loop rate, and the launcher
# publishes /mission/start. Every key is a declared parameter of uav_tactics_control/mpc_node.py
# (test_params_yaml.py checks it). Floats always carry a decimal point.
/**:
  ros__parameters:
    use_sim_time: false
    lockstep: false
    model: ''                      # '' = the scenario's model (R1)
    models_file: ''
    mpc_dt_s: 0.0                  # 0 = the scenario's timing (0.5 s)
    inner_rate_hz: 0.0             # 0 = the scenario's timing (50 Hz, the Gumstix setpoint stream)
    odom_timeout_s: 0.1            # Motive streams at >= 100 Hz; 0.1 s = 10 lost frames (MRS practice)
    predict_odometry: true         # the pose is ~10-30 ms old at a tick: predict it to the tick (S-1)
    setpoint_latency_s: 0.015      # driver link tick (50 Hz: 10 ms mean wait) + transport + Gumstix loop
    target_timeout_s: 0.0          # 0 = the scenario's decision.target_timeout_s
    land_descent_mps: 0.2          # a gentle landing of a Qball-X4 from 1 m in 5 s
    emergency_descent_mps: 0.3
    landed_altitude_m: 0.1         # rigid-body origin a few cm above the floor when landed
    max_future_stamp_s: 0.1        # driver and controller may run on machines with slightly skewed clocks
    max_stamp_age_s: 1.0
    arena_margin_m: 1.0            # the lab's mocap volume: a pose 1 m outside the arena is a glitch
    max_odom_speed_mps: 5.0
    max_setpoint_speed_mps: 2.0    # 0.2 m per 0.1 s: a tighter last-resort limit in a 5 x 3 m arena
    max_solver_failures: 4         # 2 s of failed MPC ticks, then hold
    start_wait_s: 2.0
    qos_event_warnings: false      # true: rclpy's incompatible QoS/type warnings (costs per round)
    force_solver_failure: 0
    force_solver_failure_from: 0
    # Control core (uav_tactics_control.core.ControlConfig; SPEC §2.2, §4, §5, §9): the paper's values.
    horizon_steps: 8
    q_formation: [20.0, 20.0, 5.0, 5.0]
    r_formation: [0.5, 0.5]
    alpha_r: 1.0
    beta: 20.0
    rho: 2.0
    zeta: 2.0
    r_u: [0.5, 2.0]
    r_delta: [1.0, 4.0]
    u1_max_mps2: 0.5
    u2_max_radps2: 0.25
    radius_desired_m: 1.0
    phi_dot_desired_radps: 0.15
    gamma_phi: 0.5
    r_min_eff_m: 0.2
    r_max_m: 5.0
    phi_dot_max_radps: 0.5
    r_dot_max_mps: 0.5
    fl_min_radius_m: 0.05
    blend_time_s: 5.0
    slack_weight: 10000.0
    separation_m: 0.6
    separation_range_m: 3.0
    max_separation_peers: 3
    rejoin_distance_m: 0.2
    speed_governor_gain_1ps: 4.0
    solver: daqp
    osqp_eps_abs: 1.0e-06
    osqp_eps_rel: 1.0e-06
    osqp_polish: true
    osqp_max_iter: 4000
