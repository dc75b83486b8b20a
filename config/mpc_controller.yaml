# mpc_controller parameters for the simulation (sim values). Per-run values (uav_id, scenario_file,
# use_sim_time, lockstep) come from <run>/params.yaml, given after this file. Every key is a declared
# parameter of uav_tactics_control/mpc_node.py (test_params_yaml.py checks it); units are in the names
# and in the parameter descriptions. Floats always carry a decimal point.
/**:
  ros__parameters:
    lockstep: true
    model: ''                      # '' = the scenario's model (R1 in paper_sim)
    models_file: ''                # '' = config/models.yaml of the repository
    mpc_dt_s: 0.0                  # 0 = the scenario's timing.mpc_dt_s (0.5 s)
    inner_rate_hz: 0.0             # 0 = the scenario's timing.inner_rate_hz (50 Hz)
    odom_timeout_s: 0.1            # 5 inner-loop ticks at 50 Hz (MRS UAV system practice: ~0.1 s)
    predict_odometry: true         # latency compensation; the age is 0 in lockstep
    setpoint_latency_s: 0.0        # the sim applies a setpoint at its tick
    target_timeout_s: 0.0          # 0 = the scenario's decision.target_timeout_s
    land_descent_mps: 0.2
    emergency_descent_mps: 0.3
    landed_altitude_m: 0.1
    max_future_stamp_s: 0.05       # lockstep: odom t_k may arrive one tick before /clock = t_k
    max_stamp_age_s: 1.0
    arena_margin_m: 10.0
    max_odom_speed_mps: 20.0
    max_setpoint_speed_mps: 4.0    # last-resort limit, 0.4 m per 0.1 s (S6: 0.5 m per 0.1 s)
    max_solver_failures: 8         # 4 s at 0.5 s per MPC tick (the horizon)
    start_wait_s: 10.0             # lockstep: the sim waits for us, so a restarted controller can wait
                                   # for its decision node's latched tactic on a loaded machine
    qos_event_warnings: false      # true: rclpy's incompatible QoS/type warnings (costs per round)
    force_solver_failure: 0
    force_solver_failure_from: 0
    # Control core (uav_tactics_control.core.ControlConfig; SPEC §2.2, §4, §5, §9).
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
