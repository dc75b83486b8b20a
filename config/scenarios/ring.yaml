# RING (SPEC §7.3 and §9): the paper_sim geometry with capacity 3, so all three UAVs encircle (N_e = 3) and the
# gaps converge to 2 pi / 3. UAV1, UAV2 and UAV3 pass the target at 0, 1.7 and 3.4 m, inside the 5 m gate.
format_version: 1
name: ring
description: Ring, 3 UAVs all encircle the target at (20, 2), capacity 3
duration_s: 300.0
model: R1
seed: 1
timing:
  mpc_dt_s: 0.5
  inner_rate_hz: 50.0
  sim_rate_hz: 100.0
  decision_dt_s: 0.5
formation:
  topology: chain
  altitude_m: 1.0
  max_speed_mps: 0.5
  path:
    start_m: [0.0, 2.0]
    legs:
      - {duration_s: 1000.0, velocity_mps: [0.2, 0.0]}
uavs:
  - {id: 1, initial_m: [0.0, 2.0], slot_m: [0.0, 0.0]}
  - {id: 2, initial_m: [0.0, 0.0], slot_m: [0.0, -1.7]}
  - {id: 3, initial_m: [0.0, -2.0], slot_m: [0.0, -3.4]}
targets:
  - {id: 1, position_m: [20.0, 2.0], velocity_mps: [0.0, 0.0], appear_s: 0.0, threat: 0.1, importance: 0.95,
     max_encirclers: 3}
decision:
  sensing_radius_m: 30.0
  communication_radius_m: 50.0
  switch_distance_m: 5.0
  target_timeout_s: 5.0
  rulebase: config/rulebase.yaml
arena:
  x_m: [-50.0, 100.0]
  y_m: [-50.0, 50.0]
  z_m: [0.0, 3.0]
setpoint_box:
  x_m: [-50.0, 100.0]
  y_m: [-50.0, 50.0]
  z_m: [0.0, 2.8]
criteria:
  - {id: RING, description: 'from 60 s after the last switch: gaps 2 pi / 3 +/- 0.05 rad, |r - 1| <= 0.05 m, |phi_dot - 0.15| <= 0.01 rad/s',
     params: {encirclers: [1, 2, 3], after_last_switch_s: 60.0, gap_tol_rad: 0.05, radius_m: 1.0, tol_m: 0.05,
              angular_speed_radps: 0.15, tol_radps: 0.01}}
  - {id: S7, description: 'UAV1, UAV2 and UAV3 execute ENCIRCLEMENT from their switch on',
     params: {encirclers: [1, 2, 3], formation: []}}
  - {id: S5, description: 'UAV1: once inside 5 m, r <= 5 m; |phi_dot| <= 0.5 rad/s throughout',
     params: {uav: 1, r_max_m: 5.0, phi_dot_max_radps: 0.5}}
  - {id: S6, description: 'setpoint moves at most 0.5 m per 0.1 s', params: {max_step_m: 0.5, window_s: 0.1}}
  - {id: SEP, description: 'no two UAVs closer than 0.6 m', params: {min_separation_m: 0.6}}
  - {id: BOX, description: 'every setpoint finite and inside the setpoint box', params: {}}
