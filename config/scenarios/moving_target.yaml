# MOVING_TARGET (SPEC §9): as ring (capacity 3), the target leaving (20, 2) at 0.05 m/s along -y; all three UAVs
# pass the gate (at about 75, 78 and 88 s). Radius and gap errors must stay within twice the stationary bounds.
format_version: 1
name: moving_target
description: Moving target, 3 UAVs encircle a target leaving (20, 2) at 0.05 m/s along -y, capacity 3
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
  - {id: 1, position_m: [20.0, 2.0], velocity_mps: [0.0, -0.05], appear_s: 0.0, threat: 0.1, importance: 0.95,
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
  - {id: MOVING, description: 'from 60 s after the last switch: gaps 2 pi / 3 +/- 0.1 rad and |r - 1| <= 0.1 m (twice the stationary bounds)',
     params: {encirclers: [1, 2, 3], after_last_switch_s: 60.0, gap_tol_rad: 0.1, radius_m: 1.0, tol_m: 0.1}}
  - {id: S7, description: 'UAV1, UAV2 and UAV3 execute ENCIRCLEMENT from their switch on',
     params: {encirclers: [1, 2, 3], formation: []}}
  - {id: S6, description: 'setpoint moves at most 0.5 m per 0.1 s', params: {max_step_m: 0.5, window_s: 0.1}}
  - {id: SEP, description: 'no two UAVs closer than 0.6 m', params: {min_separation_m: 0.6}}
  - {id: BOX, description: 'every setpoint finite and inside the setpoint box', params: {}}
