# The lab's addresses for a 3-Qball-X4 lab (read by scripts/launch_lab.py).
# EVERY value containing PLACEHOLDER must be replaced by the lab's own before a flight: the
# qball_driver refuses to start while one is left. Keep real addresses out of the repository
# (copy this file, e.g. to config/lab_local.yaml, and pass it with --lab-config).
# Shared defaults of the drivers: config/qball_driver_lab.yaml. Parameter meanings: driver_core.py.
format_version: 1
description: 'Three Qball-X4 with OptiTrack (Motive NatNet, unicast) and a Gumstix each'
qball_driver:
  natnet_server_address: 'MOTIVE_PC_ADDRESS_PLACEHOLDER'
  natnet_command_port: 1510
  natnet_data_port: 1511
  natnet_multicast_group: ''
  up_axis: 'y'                  # check Motive's Streaming > Up Axis; and note the calibration square
  gumstix_frame: 'world'        # or 'motive': verify with a hover and a single-axis step
uavs:
  - id: 1
    rigid_body_id: 1
    gumstix_uri: 'tcpip://GUMSTIX_1_ADDRESS_PLACEHOLDER:18000'
    gumstix_role: 'client'      # the Gumstix model is a Stream Server on 18000
  - id: 2
    rigid_body_id: 2
    gumstix_uri: 'tcpip://GUMSTIX_2_ADDRESS_PLACEHOLDER:18000'
    gumstix_role: 'client'
  - id: 3
    rigid_body_id: 3
    gumstix_uri: 'tcpip://GUMSTIX_3_ADDRESS_PLACEHOLDER:18000'
    gumstix_role: 'client'
# The target is a rigid body too; exactly one driver publishes it as /target1/odom.
target_rigid_body_ids: [4]
target_driver_uav: 1
