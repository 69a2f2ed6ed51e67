# Environment for using hill_rig_ros from .venv; source it (bash or zsh):
#     source scripts/env.sh
# ./scripts/main and ./scripts/test source it themselves after ./scripts/bootstrap.
# Sets only what is missing or must point at this checkout; it can be sourced twice.
#
#   PATH                            .venv/bin first: hill-rig, rig_node, experiment_client,
#                                   analysis_node, python (the venv's)
#   VIRTUAL_ENV                     .venv (as `activate` would; the prompt is left alone)
#   AMENT_PREFIX_PATH               .venv prepended: without it ament_index_python, rclpy's
#                                   rmw loading and `ros2 run` find neither the ROS wheels
#                                   nor hill_rig_ros (the wheels do not set it)
#   RMW_IMPLEMENTATION              rmw_fastrtps_cpp unless set (the only rmw wheel)
#   ROS_AUTOMATIC_DISCOVERY_RANGE   LOCALHOST unless set: DDS stays on this machine
#                                   (pytest runs use OFF, see test/conftest.py)
#   FASTDDS_DEFAULT_PROFILES_FILE   the shipped discovery profile unless set
#                                   (.venv/share/hill_rig_ros/config/fastdds_profile.xml)
#   ROS_LOG_DIR                     .venv/log/ros unless set (instead of ~/.ros/log)
# ROS_DOMAIN_ID is not touched (default 0); set it to keep several rigs apart.
# HILL_RIG_VENV, if exported by you, names another venv location (as for bootstrap).

if [ -n "${BASH_VERSION:-}" ]; then
    _hill_rig_env_file=${BASH_SOURCE[0]}
elif [ -n "${ZSH_VERSION:-}" ]; then
    eval '_hill_rig_env_file=${(%):-%x}'
else
    _hill_rig_env_file=${HILL_RIG_ROOT:+$HILL_RIG_ROOT/scripts/env.sh}
fi
if [ -z "${_hill_rig_env_file:-}" ] || [ ! -f "$_hill_rig_env_file" ]; then
    echo "scripts/env.sh: source it from bash or zsh (or set HILL_RIG_ROOT)" >&2
    return 1 2>/dev/null || exit 1
fi

# Not exported: another checkout's scripts must not inherit this one's venv.
_hill_rig_root=$(CDPATH='' cd -- "$(dirname -- "$_hill_rig_env_file")/.." && pwd)
_hill_rig_venv=${HILL_RIG_VENV:-$_hill_rig_root/.venv}
unset _hill_rig_env_file _hill_rig_root

if [ ! -f "$_hill_rig_venv/share/ament_index/resource_index/packages/hill_rig_ros" ]; then
    echo "scripts/env.sh: $_hill_rig_venv is not set up yet; run ./scripts/bootstrap (or ./scripts/test) first" >&2
    unset _hill_rig_venv
    return 1 2>/dev/null || exit 1
fi

# Put $2 first in the :-list in variable $1 (moving it there if it is already present).
_hill_rig_prepend() {
    eval "_hill_rig_cur=:\${$1:-}:"
    while case $_hill_rig_cur in *":$2:"*) true ;; *) false ;; esac; do
        _hill_rig_cur=${_hill_rig_cur%%":$2:"*}:${_hill_rig_cur#*":$2:"}
    done
    _hill_rig_cur=${_hill_rig_cur#:}
    _hill_rig_cur=${_hill_rig_cur%:}
    eval "export $1=\"\$2\${_hill_rig_cur:+:\$_hill_rig_cur}\""
    unset _hill_rig_cur
}
_hill_rig_prepend PATH "$_hill_rig_venv/bin"
_hill_rig_prepend AMENT_PREFIX_PATH "$_hill_rig_venv"
unset -f _hill_rig_prepend

export VIRTUAL_ENV="$_hill_rig_venv"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export FASTDDS_DEFAULT_PROFILES_FILE="${FASTDDS_DEFAULT_PROFILES_FILE:-$_hill_rig_venv/share/hill_rig_ros/config/fastdds_profile.xml}"
export ROS_LOG_DIR="${ROS_LOG_DIR:-$_hill_rig_venv/log/ros}"
unset _hill_rig_venv
# zsh caches command paths; make it see .venv/bin now.
[ -n "${ZSH_VERSION:-}" ] && rehash
true
