# Defaults of every qball_driver in the lab (ROS-parameter shaped; the launcher adds the per-UAV
# values of config/lab.yaml or config/lab_hil.yaml after this file). Meanings, units and ranges:
# the parameter descriptions (ros2 param describe /uav1/qball_driver <name>) and
# src/qball_driver/qball_driver/driver_core.py (PARAMETERS). Floats keep their decimal point.
/**/qball_driver:
  ros__parameters:
    use_sim_time: false            # hardware: wall time only (the driver refuses sim time)
    natnet_command_port: 1510
    natnet_data_port: 1511
    natnet_multicast_group: ''     # unicast
    natnet_keepalive_period_s: 2.0
    natnet_connect_retry_s: 0.5
    up_axis: 'y'                   # Motive's default streaming up axis
    mocap_timeout_s: 0.2
    recovery_frames: 3
    max_latency_s: 0.1
    velocity_time_constant_s: 0.03
    velocity_max_gap_s: 0.1
    gumstix_role: 'client'
    gumstix_frame: 'world'
    setpoint_rate_hz: 50.0
    setpoint_timeout_s: 0.5
    yaw_setpoint_rad: 0.0
    # Arena of the paper's lab (SPEC 7.2): X in [-2.5, 2.5], Y in [-1.5, 1.5], height <= 2.8 m.
    arena_x_min_m: -2.5
    arena_x_max_m: 2.5
    arena_y_min_m: -1.5
    arena_y_max_m: 1.5
    arena_z_min_m: 0.0
    arena_z_max_m: 2.8
    # Setpoint message layout (raw little-endian float64, QUARC stream): X_d, Y_d, Z_d, yaw,
    # sequence number, then fill. Read the real layout from the Gumstix Simulink model.
    gumstix_n_doubles: 8
    gumstix_x_index: 0
    gumstix_y_index: 1
    gumstix_z_index: 2
    gumstix_yaw_index: 3
    gumstix_heartbeat_index: 4
    gumstix_measured_x_index: -1
    gumstix_measured_y_index: -1
    gumstix_measured_z_index: -1
    gumstix_measured_yaw_index: -1
    gumstix_stop_index: -1
    gumstix_stop_value: 1.0
    gumstix_stop_z_m: -1.0
    gumstix_fill_value: 0.0
    gumstix_connect_timeout_s: 1.0
    gumstix_backoff_initial_s: 0.1
    gumstix_backoff_max_s: 1.0
