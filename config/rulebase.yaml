# uav_tactics rule base of the fuzzy tactic decision (written by train_fql)
format_version: 1
rule_order: l = 15 * i_threat + 5 * j_importance + k_distance (from 0); threat and importance sets SS
  MM LL, distance sets SS MS MM ML LL
# one line per (threat, importance); columns: distance SS MS MM ML LL
consequents: [
  0, 0, 0, 0, 0,  # threat SS, importance SS
  0, 0, 0, 0, 0,  # threat SS, importance MM
  1, 0, 0, 0, 0,  # threat SS, importance LL
  0, 0, 0, 0, 0,  # threat MM, importance SS
  0, 0, 0, 0, 0,  # threat MM, importance MM
  1, 0, 1, 0, 0,  # threat MM, importance LL
  0, 0, 0, 0, 0,  # threat LL, importance SS
  0, 0, 0, 0, 0,  # threat LL, importance MM
  1, 0, 0, 0, 0   # threat LL, importance LL
]
q_table:  # [q(l, formation), q(l, encirclement)]
  - [40.9595029658017, 39.21685592594616]  # l=0 threat SS importance SS distance SS -> 0
  - [51.74110107569923, 50.91320365833889]  # l=1 threat SS importance SS distance MS -> 0
  - [44.26416262023322, 43.40647178589177]  # l=2 threat SS importance SS distance MM -> 0
  - [48.62734719471216, 47.715519653150295]  # l=3 threat SS importance SS distance ML -> 0
  - [32.67750122568264, 31.817522484807995]  # l=4 threat SS importance SS distance LL -> 0
  - [23.304636799845742, 22.70567383466602]  # l=5 threat SS importance MM distance SS -> 0
  - [23.353239224555686, 22.836910880797685]  # l=6 threat SS importance MM distance MS -> 0
  - [22.682857913364018, 22.170477721424263]  # l=7 threat SS importance MM distance MM -> 0
  - [26.355956538916406, 25.909008445302884]  # l=8 threat SS importance MM distance ML -> 0
  - [19.48669705161958, 19.02270587385741]  # l=9 threat SS importance MM distance LL -> 0
  - [20.905472028471852, 22.634498168768467]  # l=10 threat SS importance LL distance SS -> 1
  - [14.313204375720996, 14.220502676351252]  # l=11 threat SS importance LL distance MS -> 0
  - [7.193663637257454, 7.12734000535571]  # l=12 threat SS importance LL distance MM -> 0
  - [7.004755298060534, 6.95094290565375]  # l=13 threat SS importance LL distance ML -> 0
  - [6.031000267245861, 5.919829530172055]  # l=14 threat SS importance LL distance LL -> 0
  - [44.05987314392521, 39.37285387144913]  # l=15 threat MM importance SS distance SS -> 0
  - [52.159595927844876, 51.438964239829794]  # l=16 threat MM importance SS distance MS -> 0
  - [44.743659813936354, 43.74775553170671]  # l=17 threat MM importance SS distance MM -> 0
  - [49.99165305540632, 49.10987200627457]  # l=18 threat MM importance SS distance ML -> 0
  - [29.776205732127803, 28.91464965919868]  # l=19 threat MM importance SS distance LL -> 0
  - [24.84910559659508, 24.519923119731068]  # l=20 threat MM importance MM distance SS -> 0
  - [24.326330006074542, 23.959767792190927]  # l=21 threat MM importance MM distance MS -> 0
  - [23.04025353976615, 22.538150409184038]  # l=22 threat MM importance MM distance MM -> 0
  - [25.611011379453522, 25.172596522173535]  # l=23 threat MM importance MM distance ML -> 0
  - [21.885564194616915, 21.40008295423297]  # l=24 threat MM importance MM distance LL -> 0
  - [20.862684623850136, 24.163496106550685]  # l=25 threat MM importance LL distance SS -> 1
  - [12.59315163143637, 12.552557991045882]  # l=26 threat MM importance LL distance MS -> 0
  - [7.647767492549926, 7.684035778986216]  # l=27 threat MM importance LL distance MM -> 1
  - [7.743275921645713, 7.567707223327272]  # l=28 threat MM importance LL distance ML -> 0
  - [5.996857882505057, 5.896410573802513]  # l=29 threat MM importance LL distance LL -> 0
  - [44.96394204198673, 42.08279243804399]  # l=30 threat LL importance SS distance SS -> 0
  - [48.59620915234685, 48.075722494523475]  # l=31 threat LL importance SS distance MS -> 0
  - [41.709926147135576, 40.86418513559115]  # l=32 threat LL importance SS distance MM -> 0
  - [46.926710764742204, 46.13754654003376]  # l=33 threat LL importance SS distance ML -> 0
  - [33.2415491147837, 32.587612507635434]  # l=34 threat LL importance SS distance LL -> 0
  - [20.774614743865754, 19.86419049378308]  # l=35 threat LL importance MM distance SS -> 0
  - [24.58872996807494, 24.114860802602333]  # l=36 threat LL importance MM distance MS -> 0
  - [22.584479133469735, 22.16612465157752]  # l=37 threat LL importance MM distance MM -> 0
  - [28.325720490594847, 27.89928276865823]  # l=38 threat LL importance MM distance ML -> 0
  - [18.226464246570945, 17.7467958258143]  # l=39 threat LL importance MM distance LL -> 0
  - [17.65324856424068, 17.743105054353844]  # l=40 threat LL importance LL distance SS -> 1
  - [16.20859455330699, 16.114741115591762]  # l=41 threat LL importance LL distance MS -> 0
  - [7.0288937331704116, 6.913173608531543]  # l=42 threat LL importance LL distance MM -> 0
  - [8.044581923256986, 7.878360975513275]  # l=43 threat LL importance LL distance ML -> 0
  - [5.333270491325066, 5.1304327047334235]  # l=44 threat LL importance LL distance LL -> 0
learning_factors:
  alpha_q: 0.1
  alpha_q_end: 0.02
  gamma_q: 0.98
  eps_exp_start: 0.2
  eps_exp_end: 0.02
  decision_period_s: 0.5
reward_mode: importance_weighted
seed: 1
training_scenario:
  n_uavs: 3
  mission_s: 120.0
  decision_period_s: 0.5
  inner_rate_hz: 10.0
  d_sep_m: 1.7
  speed_mps: 0.2
  initial_offset_m: 0.2
  sensing_radius_m: 30.0
  communication_radius_m: 50.0
  switch_distance_m: 5.0
  target_timeout_s: 5.0
  target_ahead_m:
  - 0.0
  - 28.0
  target_cross_margin_m: 3.0
  moving_fraction: 0.3
  target_max_speed_mps: 0.05
  capacity: 0
  model: R1
  reward:
    reward_mode: importance_weighted
    d_sep_m: 1.7
    radius_m: 1.0
    danger_radius_m: 2.0
    hazard_rate_per_s: 0.016666666666666666
  simulator: uav_tactics_control.closed_loop.ClosedLoop + UavControlCore
  batch_size: 4
training_summary:
  missions: 1000
  transitions: 1076655
  mean_return_first_100: 86.2202886581435
  mean_return_last_100: 107.12278161315147
  mean_return_all: 94.08851049351067
  mean_encirclers_last_100: 1.47
  mean_damaged_last_100: 0.49
  wall_s: 2105.8226079629994
  missions_per_s: 0.47487380761255965
git_commit: 74a07b8f99915d8aeac1b74a6972577ddd1367d4
created: '2026-12-12T13:01:21Z'
