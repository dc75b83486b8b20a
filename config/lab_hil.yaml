# Hardware-in-the-loop stand-in of config/lab.yaml: fake_motive and one fake_gumstix per UAV, all
# on 127.0.0.1 (scripts/launch_lab.py --hil). Both Gumstix roles are exercised: UAV2's driver
# listens and its fake_gumstix connects; UAV1's and UAV3's drivers connect.
format_version: 1
description: 'Loopback HIL: fake_motive + 3 fake_gumstix on 127.0.0.1'
qball_driver:
  natnet_server_address: '127.0.0.1'
  natnet_command_port: 11510
  natnet_data_port: 11511
  natnet_multicast_group: ''
  up_axis: 'y'
  gumstix_frame: 'world'
uavs:
  - id: 1
    rigid_body_id: 1
    gumstix_uri: 'tcpip://127.0.0.1:18101'
    gumstix_role: 'client'
  - id: 2
    rigid_body_id: 2
    gumstix_uri: 'tcpip://127.0.0.1:18102'
    gumstix_role: 'server'
  - id: 3
    rigid_body_id: 3
    gumstix_uri: 'tcpip://127.0.0.1:18103'
    gumstix_role: 'client'
target_rigid_body_ids: [4]
target_driver_uav: 1
