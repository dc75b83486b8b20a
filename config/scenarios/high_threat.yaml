# HIGH_THREAT (SPEC §9): the paper_sim geometry with a high-threat, low-importance target: nobody wishes to
# encircle, so nobody executes ENCIRCLEMENT and the formation criteria hold for the whole run.
format_version: 1
name: high_threat
description: High threat, 3 UAVs pass a target at (20, 2) of threat 0.9 and importance 0.5 in formation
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
    start_m: [0.0, 2.0]
    legs:
      - {duration_s: 1000.0, velocity_mps: [0.2, 0.0]}
uavs:
  - {id: 1, initial_m: [0.0, 2.0], slot_m: [0.0, 0.0]}
  - {id: 2, initial_m: [0.0, 0.0], slot_m: [0.0, -1.7]}
  - {id: 3, initial_m: [0.0, -2.0], slot_m: [0.0, -3.4]}
targets:
  - {id: 1, position_m: [20.0, 2.0], velocity_mps: [0.0, 0.0], appear_s: 0.0, threat: 0.9, importance: 0.5,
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
  - {id: S7, description: 'nobody executes ENCIRCLEMENT: UAV1, UAV2 and UAV3 FORMATION throughout',
     params: {encirclers: [], formation: [1, 2, 3]}}
  - {id: S1, description: 'formation separations 1.7 +/- 0.05 m and line abreast from 40 s to the end',
     params: {from_s: 40.0, tol_m: 0.05}}
  - {id: S2, description: 'every UAV speed 0.2 +/- 0.02 m/s from 40 s to the end',
     params: {from_s: 40.0, speed_mps: 0.2, tol_mps: 0.02}}
  - {id: S6, description: 'setpoint moves at most 0.5 m per 0.1 s', params: {max_step_m: 0.5, window_s: 0.1}}
  - {id: SEP, description: 'no two UAVs closer than 0.6 m', params: {min_separation_m: 0.6}}
  - {id: BOX, description: 'every setpoint finite and inside the setpoint box', params: {}}
