# FAULT (issue 7 item 1): UAV2's mocap drops out for 0.5 s during the formation phase. The UAVs start at their
# slots, so the formation has settled before the fault. Expected: its controller enters MODE_FAILSAFE
# (REASON_ODOM_STALE) within one inner-loop tick of the 0.1 s odometry timeout, holds the last valid position, and
# leaves the failsafe by itself when its odometry returns (ControllerState).
# CI runs a short window of it (scripts/fault_campaign.py SHORT_S); criteria marked full_only are judged
# in the full run only. Judged by scripts/uav_tactics_tools/faults.py: see docs/fault_campaign.md.
format_version: 1
name: fault_mocap_formation_0p5s
description: "Fault: UAV2 mocap dropout 0.5 s during formation"
duration_s: 90.0
model: R1
seed: 1
timing: {mpc_dt_s: 0.5, inner_rate_hz: 50.0, sim_rate_hz: 100.0, decision_dt_s: 0.5}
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
  - {id: 2, initial_m: [0.0, 0.3], slot_m: [0.0, -1.7]}
  - {id: 3, initial_m: [0.0, -1.4], slot_m: [0.0, -3.4]}
targets:
  - {id: 1, position_m: [40.0, 2.0], velocity_mps: [0.0, 0.0], appear_s: 0.0, threat: 0.2, importance: 0.9,
     max_encirclers: 1}
decision:
  sensing_radius_m: 30.0
  communication_radius_m: 50.0
  switch_distance_m: 5.0
  target_timeout_s: 5.0
  rulebase: config/rulebase.yaml
arena: {x_m: [-50.0, 100.0], y_m: [-50.0, 50.0], z_m: [0.0, 3.0]}
setpoint_box: {x_m: [-50.0, 100.0], y_m: [-50.0, 50.0], z_m: [0.0, 2.8]}
faults:
  - {kind: mocap_dropout, start_s: 15.0, duration_s: 0.5, uav_ids: [2]}
criteria:
  - {id: S1, description: 'formation separations 1.7 +/- 0.05 m and line abreast from 10 s',
     params: {from_s: 10.0, separation_m: 1.7, tol_m: 0.05}}
  - {id: S2, description: 'every UAV speed 0.2 +/- 0.02 m/s from 10 s',
     params: {from_s: 10.0, speed_mps: 0.2, tol_mps: 0.02}}
  - {id: S6, description: 'setpoint moves at most 0.5 m per 0.1 s', params: {max_step_m: 0.5, window_s: 0.1}}
  - {id: S7, description: 'UAV1, UAV2 and UAV3 execute FORMATION throughout',
     params: {encirclers: [], formation: [1, 2, 3]}}
  - {id: SEP, description: 'no two UAVs closer than 0.6 m', params: {min_separation_m: 0.6}}
  - {id: BOX, description: 'every setpoint finite and inside the setpoint box', params: {}}
