# Source this (after scripts/setup.sh) for a shell with the project's venv,
# the ROS 2 Jazzy wheels and the built workspace on its paths.
_bd_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
export VIRTUAL_ENV="$_bd_root/.venv"
export PATH="$VIRTUAL_ENV/bin:$PATH"
# The wheels install their ROS prefix into the venv itself.
export AMENT_PREFIX_PATH="$VIRTUAL_ENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export CMAKE_PREFIX_PATH="$VIRTUAL_ENV${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
if [[ -f "$_bd_root/ros_ws/install/local_setup.bash" ]]; then
  # colcon's setup scripts read unset variables.
  case $- in *u*) _bd_u=1; set +u ;; *) _bd_u=0 ;; esac
  # shellcheck disable=SC1091
  source "$_bd_root/ros_ws/install/local_setup.bash"
  [[ $_bd_u == 1 ]] && set -u
  unset _bd_u
fi
unset _bd_root
