# FAULT (issue 7 item 1), HIL tier (a fault_hil_* scenario runs on the HIL emulators only, in the full tier:
# launch_lab.py --hil, real time): the lab geometry of fault_gumstix_drop / paper_lab, since the lab drivers clamp
# every setpoint to the lab arena (the sim-tier scenarios fly tens of metres). every UAV's rigid body is untracked in fake_motive for 2 s at 40 s, during the formation legs of the
# paper's lab mission (before the target appears at 50 s). Expected: every controller enters MODE_FAILSAFE
# (ODOM_STALE) within one inner-loop tick of the 0.1 s odometry timeout and leaves it when its odometry returns.
# Judged by scripts/uav_tactics_tools/faults.py: see docs/fault_campaign.md.
format_version: 1
name: fault_hil_mocap_all_2s
description: 'Fault: every UAV loses mocap for 2 s during formation (HIL)'
duration_s: 180.0
model: R1
seed: 1
timing:
  mpc_dt_s: 0.5
  inner_rate_hz: 50.0
  sim_rate_hz: 100.0
  decision_dt_s: 0.5
formation:
  topology: star               # the lab's geometry references the chain head (SPEC §9 "Formation roles")
  altitude_m: 1.0
  max_speed_mps: 0.5
  path:
    start_m: [0.0, 1.0]        # the virtual leader starts at UAV1's slot
    legs:
      - {duration_s: 20.0, velocity_mps: [0.0, 0.0]}     # hover_s = 20 s
      - {duration_s: 10.0, velocity_mps: [0.0, -0.2]}    # Y +1.0 -> -1.0
      - {duration_s: 10.0, velocity_mps: [0.0, 0.2]}     # at the arena edge: back to +1.0
      - {duration_s: 10.0, velocity_mps: [0.0, -0.2]}
      - {duration_s: 10.0, velocity_mps: [0.0, 0.2]}
      - {duration_s: 1000.0, velocity_mps: [0.0, 0.0]}
uavs:
  - {id: 1, initial_m: [0.0, 1.0], slot_m: [0.0, 0.0]}
  - {id: 2, initial_m: [1.7, 1.0], slot_m: [1.7, 0.0], clear_point_m: [2.1, 1.2]}
  - {id: 3, initial_m: [-1.7, 1.0], slot_m: [-1.7, 0.0], clear_point_m: [-2.1, 1.2]}
targets:
  - {id: 1, position_m: [0.0, 0.0], velocity_mps: [0.0, 0.0], appear_s: 50.0, threat: 0.2, importance: 0.9,
     max_encirclers: 1}
decision:
  sensing_radius_m: 3.0
  communication_radius_m: 5.0
  switch_distance_m: 5.0
  target_timeout_s: 5.0
  rulebase: config/rulebase.yaml
arena:
  x_m: [-2.5, 2.5]
  y_m: [-1.5, 1.5]
  z_m: [0.0, 2.8]
setpoint_box:
  x_m: [-2.5, 2.5]
  y_m: [-1.5, 1.5]
  z_m: [0.0, 2.5]
faults:
  - {kind: mocap_dropout, start_s: 40.0, duration_s: 2.0, uav_ids: []}
criteria:
  - {id: L1, description: 'formation X-separations 1.7 m and Y-separation 0 +/- 0.05 m over [hover end + 10 s, t_s]',
     params: {from_s: 30.0, tol_m: 0.05, pairs: [[1, 2], [1, 3]]}}
  - {id: L2, description: 'UAV1 |r - 1| <= 0.05 m and |phi_dot - 0.15| <= 0.01 rad/s from t_s + 60 s',
     params: {uav: 1, after_switch_s: 60.0, radius_m: 1.0, tol_m: 0.05, angular_speed_radps: 0.15,
              tol_radps: 0.01, full_only: true}}
  - {id: L3, description: 'every UAV inside the arena at all times; no two UAVs closer than 0.6 m',
     params: {min_separation_m: 0.6}}
  - {id: S7, description: 'UAV1 executes ENCIRCLEMENT from t_s on; UAV2 and UAV3 FORMATION throughout',
     params: {encirclers: [1], formation: [2, 3]}}
  - {id: S6, description: 'setpoint moves at most 0.5 m per 0.1 s', params: {max_step_m: 0.5, window_s: 0.1}}
  - {id: SEP, description: 'no two UAVs closer than 0.6 m', params: {min_separation_m: 0.6}}
  - {id: BOX, description: 'every setpoint finite and inside the setpoint box', params: {}}
