# shellcheck shell=bash
# Network hygiene defaults of uav_tactics (sourced by scripts/env.sh, scripts/test, scripts/demo).
# DDS discovery stays on this host unless the user exported another range on purpose (a lab deployment does;
# see the README), and every shell gets its own ROS_DOMAIN_ID so that parallel runs never see each other.
# A value the user exported wins.
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
if [ -z "${ROS_DOMAIN_ID:-}" ]; then
  # 1..101: valid for Fast DDS on Linux (ports stay below 32768) and never 0, the ROS default.
  export ROS_DOMAIN_ID=$(( ($$ % 101) + 1 ))
fi
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
