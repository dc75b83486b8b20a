# The paper's simulation (SPEC §7.1 and §9): 3 UAVs in line abreast toward a stationary target at (20, 2).
# Decisions come from the committed rule base and the capacity rule (capacity 1): UAV1 encircles, UAV2 and
# UAV3 keep the formation. 240 s of sim time.
format_version: 1
name: paper_sim
description: Paper simulation, 3 UAVs, target at (20, 2), capacity 1
duration_s: 240.0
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
    start_m: [0.0, 2.0]          # the virtual leader starts at UAV1's slot
    legs:
      - {duration_s: 1000.0, velocity_mps: [0.2, 0.0]}   # no hover in the sim (hover_s = 0)
uavs:
  - {id: 1, initial_m: [0.0, 2.0], slot_m: [0.0, 0.0]}
  - {id: 2, initial_m: [0.0, 0.0], slot_m: [0.0, -1.7]}
  - {id: 3, initial_m: [0.0, -2.0], slot_m: [0.0, -3.4]}
targets:
  - {id: 1, position_m: [20.0, 2.0], velocity_mps: [0.0, 0.0], appear_s: 0.0, threat: 0.2, importance: 0.9,
     max_encirclers: 1}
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
  - {id: S1, description: 'formation separations 1.7 +/- 0.05 m and line abreast over [40 s, t_s]',
     params: {from_s: 40.0, separation_m: 1.7, tol_m: 0.05}}
  - {id: S2, description: 'every UAV speed 0.2 +/- 0.02 m/s over [40 s, t_s]',
     params: {from_s: 40.0, speed_mps: 0.2, tol_mps: 0.02}}
  - {id: S3, description: 'UAV2-UAV3 keep 1.7 +/- 0.05 m and 0.2 +/- 0.02 m/s from t_s + 40 s',
     params: {after_switch_s: 40.0, separation_m: 1.7, tol_m: 0.05, speed_mps: 0.2, tol_mps: 0.02}}
  - {id: S4, description: 'UAV1 |r - 1| <= 0.05 m and |phi_dot - 0.15| <= 0.01 rad/s from t_s + 60 s',
     params: {after_switch_s: 60.0, radius_m: 1.0, tol_m: 0.05, angular_speed_radps: 0.15, tol_radps: 0.01}}
  - {id: S5, description: 'once inside 5 m, r <= 5 m; |phi_dot| <= 0.5 rad/s throughout',
     params: {r_max_m: 5.0, phi_dot_max_radps: 0.5}}
  - {id: S6, description: 'setpoint moves at most 0.5 m per 0.1 s', params: {max_step_m: 0.5, window_s: 0.1}}
  - {id: S7, description: 'UAV1 executes ENCIRCLEMENT from t_s on; UAV2 and UAV3 FORMATION throughout',
     params: {encirclers: [1], formation: [2, 3]}}
  - {id: S8, description: 'UAV1 cost from t_s + t_sm never rises by more than 10% of its peak, ends below 1%',
     params: {t_sm_s: 5.0, max_rise_fraction: 0.10, end_fraction: 0.01}}
  - {id: SEP, description: 'no two UAVs closer than 0.6 m', params: {min_separation_m: 0.6}}
  - {id: BOX, description: 'every setpoint finite and inside the setpoint box', params: {}}
