# FAULT (issue 7 item 1): The target leaves (20, 2) along +y at 1 m/s, twice the vehicles' maximum ground speed
# (SPEC §9). Encirclement phase: UAV1 starts 5 m before the target at (20, 2), the paper mission at its switch (t_s
# = 75 s), so UAV1 switches at once (UAV2 enters the 5 m gate 1.5 s later, when UAV1 has claimed the capacity) and
# encircles at R_D = 1 m by 15 s. The sensing radius is 8 m. Expected: UAV1 switches and follows at its speed
# limit, the target leaves every UAV's sensing radius, no packet is accepted for target_timeout_s (5 s), the latch
# is released and UAV1 rejoins the formation at its slot (within 0.2 m).
# CI runs a short window of it (scripts/fault_campaign.py SHORT_S); criteria marked full_only are judged
# in the full run only. Judged by scripts/uav_tactics_tools/faults.py: see docs/fault_campaign.md.
format_version: 1
name: fault_fleeing_target
description: "Fault: the target flees at 1 m/s (faster than max_speed_mps 0.5)"
duration_s: 90.0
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
  - {id: 1, position_m: [20.0, 2.0], velocity_mps: [0.0, 1.0], appear_s: 0.0, threat: 0.2, importance: 0.9,
     max_encirclers: 1}
decision:
  sensing_radius_m: 8.0
  communication_radius_m: 50.0
  switch_distance_m: 5.0
  target_timeout_s: 5.0
  rulebase: config/rulebase.yaml
arena: {x_m: [-50.0, 100.0], y_m: [-50.0, 50.0], z_m: [0.0, 3.0]}
setpoint_box: {x_m: [-50.0, 100.0], y_m: [-50.0, 50.0], z_m: [0.0, 2.8]}
criteria:
  - {id: S6, description: 'setpoint moves at most 0.5 m per 0.1 s', params: {max_step_m: 0.5, window_s: 0.1}}
  - {id: SEP, description: 'no two UAVs closer than 0.6 m', params: {min_separation_m: 0.6}}
  - {id: BOX, description: 'every setpoint finite and inside the setpoint box', params: {}}
