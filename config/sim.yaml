# Defaults of the sim node (qball_driver `sim`); the launcher adds scenario_file and the run's values in
# <run>/params.yaml. Every key here is a declared parameter (src/qball_driver/test/test_sim_node.py checks it).
/**:
  ros__parameters:
    lockstep: true                 # GRAPH.md lockstep; false: free running at `speed` x real time
    speed: 1.0                     # free-running speed factor [sim s per wall s]
    duration_s: 0.0                # mission length [s]; 0.0 takes the scenario's duration_s
    expect_decision_nodes: true    # wait for a decision node per UAV and its decision-tick answers
    expect_recorder: false         # the launcher sets true when it records
    recorder_node_name: recorder
    start_airborne: true           # UAVs start at the formation altitude
    models_file: ''                # empty: the repository's config/models.yaml
    use_scenario_faults: true      # apply the scenario's faults, measurement noise and disturbance
    faults: ''                     # extra faults, a YAML list in the scenario's fault schema
    republish_period_s: 0.01       # re-publication while waiting (at least), /clock = 0 before the start [s]
    republish_max_s: 0.25          # re-publication period while waiting, at most [s]; adapts in between
    absent_warning_s: 2.0          # waiting this long (wall) names the absent nodes in a warning [s]
    stale_setpoint_s: 0.5          # free running: older setpoints are rejected [s, sim time]
    end_linger_s: 0.2              # stay up after the mission, re-sending the last tick once [s, wall]
    start_ack_timeout_s: 1.0       # wait for /mission/start to be acknowledged [s, wall]
    dropout_answer_after_s: 0.1    # lockstep: the controllers' odom_timeout_s; a dropped-out UAV is waited for past it [s]
    dropout_answer_wait_s: 5.0     # lockstep: longest wait for a dropped-out controller's answer [s, wall]
