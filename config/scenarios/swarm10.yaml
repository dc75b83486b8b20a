# SWARM10: 10 UAVs in line abreast (slots 1.7 m apart) along +x, no target: the formation criteria, judged
# in lockstep. Its timing is the benchmark's (bench/graph.py measures the speed reached).
format_version: 1
name: swarm10
description: Swarm of 10 UAVs in line abreast at 0.2 m/s, no target
duration_s: 120.0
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
  - {id: 1, initial_m: [0.0, 2.0], slot_m: [0.0, -0.0]}
  - {id: 2, initial_m: [0.0, 0.0], slot_m: [0.0, -1.7]}
  - {id: 3, initial_m: [0.0, -2.0], slot_m: [0.0, -3.4]}
  - {id: 4, initial_m: [0.0, -4.0], slot_m: [0.0, -5.1]}
  - {id: 5, initial_m: [0.0, -6.0], slot_m: [0.0, -6.8]}
  - {id: 6, initial_m: [0.0, -8.0], slot_m: [0.0, -8.5]}
  - {id: 7, initial_m: [0.0, -10.0], slot_m: [0.0, -10.2]}
  - {id: 8, initial_m: [0.0, -12.0], slot_m: [0.0, -11.9]}
  - {id: 9, initial_m: [0.0, -14.0], slot_m: [0.0, -13.6]}
  - {id: 10, initial_m: [0.0, -16.0], slot_m: [0.0, -15.3]}
targets: []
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
  - {id: S1, description: 'formation separations 1.7 +/- 0.05 m and line abreast from 40 s to the end',
     params: {from_s: 40.0, tol_m: 0.05}}
  - {id: S2, description: 'every UAV speed 0.2 +/- 0.02 m/s from 40 s to the end',
     params: {from_s: 40.0, speed_mps: 0.2, tol_mps: 0.02}}
  - {id: S7, description: 'nobody executes ENCIRCLEMENT', params: {encirclers: [], formation: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]}}
  - {id: S6, description: 'setpoint moves at most 0.5 m per 0.1 s', params: {max_step_m: 0.5, window_s: 0.1}}
  - {id: SEP, description: 'no two UAVs closer than 0.6 m', params: {min_separation_m: 0.6}}
  - {id: BOX, description: 'every setpoint finite and inside the setpoint box', params: {}}
