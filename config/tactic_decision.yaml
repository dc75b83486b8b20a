# Defaults of /uav<i>/tactic_decision (uav_tactics_decision/decision_node.py). The launcher adds a per-run
# params file with uav_id, scenario_file, use_sim_time and lockstep.
#
# Precedence: the scenario file's `decision` section (sensing/communication radius, switch distance, target
# timeout, packet period, hop limit, rule base) is used unless the parameter of the same name below is SET:
# a value > 0 (hop_limit: >= 0; rulebase_file: non-empty) overrides the scenario. The target table (threat,
# importance, max_encirclers per target id) and the timing (inner-loop rate, decision period) always come
# from the scenario.
/**:
  ros__parameters:
    rulebase_file: ''                    # '' = the scenario's decision.rulebase (relative: cwd, then the repo)
    sensing_radius_m: 0.0                # [m] 0 = scenario
    communication_radius_m: 0.0          # [m] 0 = scenario
    switch_distance_m: 0.0               # [m] 0 = scenario
    target_timeout_s: 0.0                # [s] 0 = scenario
    packet_period_s: 0.0                 # [s] 0 = scenario
    hop_limit: -1                        # -1 = scenario
    stamp_future_tolerance_s: 1.0        # [s] packets stamped later than now + this are rejected
    relatch_wait_s: 10.0                 # [s, wall] longest wait for the controller's state before deciding
    lockstep_wait_s: 1.0                 # [s, wall] lockstep: wait for a peer's t_(k-1) decision, a target's t_k sample
    blend_time_s: 5.0                    # [s] the controller's t_sm (tactic_since when re-latching)
    velocity_window_s: 1.0               # [s] least-squares window of a sensed target's velocity
    # Receive-path fault of target packets (issue 7; off by default): each received copy is dropped with
    # fault_packet_loss_probability, the rest are handed on fault_packet_delay_s later (ROS time), during
    # mission time [fault_start_s, fault_start_s + fault_duration_s) (duration 0: until the end). When both
    # are 0, the scenario's first `packet_loss` fault for this UAV applies instead (values: loss_probability,
    # delay_s, seed; its start_s and duration_s).
    fault_packet_loss_probability: 0.0
    fault_packet_delay_s: 0.0            # [s]
    fault_seed: 0
    fault_start_s: 0.0                   # [s]
    fault_duration_s: 0.0                # [s]
    # Target packet authentication (issue 7, docs/security.md). Off here (sim runs); scripts/launch_lab.py turns it
    # on and passes the lab key file (HIL and `launch_sim.py --authenticate`: a new run key file <run>/keys.yaml).
    # With a key file the node signs its packets and relays and checks every tagged packet; with
    # require_authentication it also rejects unsigned ones and refuses to start without a good key file.
    require_authentication: false
    packet_keys_file: ''                 # YAML key file, mode 0600 (scripts/make_keys.py)
