# FAULT (issue 7 item 1): Every decision node drops 30% of the received target packet copies and delays the rest by
# 200 ms (the receive-path fault of tactic_decision), for the whole flight. Encirclement phase: UAV1 starts 5 m
# before the target at (20, 2), the paper mission at its switch (t_s = 75 s), so UAV1 switches at once (UAV2 enters
# the 5 m gate 1.5 s later, when UAV1 has claimed the capacity) and encircles at R_D = 1 m by 15 s. The sensing
# radius is 4.5 m, so UAV3 knows the target from packets at the start and after it has passed it. Expected: no UAV
# loses the target (5 s timeout vs 0.5 s packet period), the decision pattern is unchanged, and the criteria hold
# throughout (no window is excluded).
# CI runs a short window of it (scripts/fault_campaign.py SHORT_S); criteria marked full_only are judged
# in the full run only. Judged by scripts/uav_tactics_tools/faults.py: see docs/fault_campaign.md.
format_version: 1
name: fault_packets_loss_delay
description: "Fault: 30% loss and 200 ms delay on received target packets"
duration_s: 120.0
model: R1
seed: 1
timing: {mpc_dt_s: 0.5, inner_rate_hz: 50.0, sim_rate_hz: 100.0, decision_dt_s: 0.5}
formation:
  topology: chain
  altitude_m: 1.0
  max_speed_mps: 0.5
  path:
    start_m: [15.0, 2.0]
    legs:
      - {duration_s: 1000.0, velocity_mps: [0.2, 0.0]}
uavs:
  - {id: 1, initial_m: [15.0, 2.0], slot_m: [0.0, 0.0]}
  - {id: 2, initial_m: [15.0, 0.3], slot_m: [0.0, -1.7]}
  - {id: 3, initial_m: [15.0, -1.4], slot_m: [0.0, -3.4]}
targets:
  - {id: 1, position_m: [20.0, 2.0], velocity_mps: [0.0, 0.0], appear_s: 0.0, threat: 0.2, importance: 0.9,
     max_encirclers: 1}
decision:
  sensing_radius_m: 4.5
  communication_radius_m: 50.0
  switch_distance_m: 5.0
  target_timeout_s: 5.0
  rulebase: config/rulebase.yaml
arena: {x_m: [-50.0, 100.0], y_m: [-50.0, 50.0], z_m: [0.0, 3.0]}
setpoint_box: {x_m: [-50.0, 100.0], y_m: [-50.0, 50.0], z_m: [0.0, 2.8]}
faults:
  - {kind: packet_loss, start_s: 0.0, duration_s: 0.0, uav_ids: [], values: {loss_probability: 0.3, delay_s: 0.2, seed: 7}}
criteria:
  - {id: S3, description: 'UAV2-UAV3 keep 1.7 +/- 0.05 m and 0.2 +/- 0.02 m/s from t_s + 40 s',
     params: {after_switch_s: 40.0, separation_m: 1.7, tol_m: 0.05, speed_mps: 0.2, tol_mps: 0.02,
              full_only: true}}
  - {id: S4, description: 'UAV1 |r - 1| <= 0.05 m and |phi_dot - 0.15| <= 0.01 rad/s from t_s + 60 s',
     params: {after_switch_s: 60.0, radius_m: 1.0, tol_m: 0.05, angular_speed_radps: 0.15, tol_radps: 0.01,
              full_only: true}}
  - {id: S5, description: 'once inside 5 m, r <= 5 m; |phi_dot| <= 0.5 rad/s throughout',
     params: {r_max_m: 5.0, phi_dot_max_radps: 0.5}}
  - {id: S6, description: 'setpoint moves at most 0.5 m per 0.1 s', params: {max_step_m: 0.5, window_s: 0.1}}
  - {id: S7, description: 'UAV1 executes ENCIRCLEMENT from t_s on; UAV2 and UAV3 FORMATION throughout',
     params: {encirclers: [1], formation: [2, 3]}}
  - {id: SEP, description: 'no two UAVs closer than 0.6 m', params: {min_separation_m: 0.6}}
  - {id: BOX, description: 'every setpoint finite and inside the setpoint box', params: {}}
