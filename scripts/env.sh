# shellcheck shell=bash
# Source this file to get a shell with the workspace ready:   . scripts/env.sh
# It activates .venv (ROS 2 Jazzy wheels), sources install/local_setup.bash (our packages) and applies the
# network defaults of scripts/ros_defaults.sh. Run scripts/setup first (./scripts/test and ./scripts/demo do).
_uav_tactics_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
if [ ! -f "$_uav_tactics_root/.venv/bin/activate" ] || [ ! -f "$_uav_tactics_root/install/local_setup.bash" ]; then
  echo "uav_tactics: the workspace is not set up; run $_uav_tactics_root/scripts/setup first" >&2
  return 1 2>/dev/null || exit 1
fi
# shellcheck disable=SC1091
. "$_uav_tactics_root/.venv/bin/activate"
# local_setup.bash reads unset variables; relax nounset while sourcing it.
case $- in *u*) _uav_tactics_nounset=1; set +u ;; *) _uav_tactics_nounset=0 ;; esac
# shellcheck disable=SC1091
. "$_uav_tactics_root/install/local_setup.bash"
[ "$_uav_tactics_nounset" = 1 ] && set -u
# shellcheck disable=SC1091
. "$_uav_tactics_root/scripts/ros_defaults.sh"
export UAV_TACTICS_ROOT="$_uav_tactics_root"
unset _uav_tactics_root _uav_tactics_nounset
