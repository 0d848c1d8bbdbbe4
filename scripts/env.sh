# Source this file (". scripts/env.sh") to use the project's venv and its colcon-built interface packages.
# It sets what `colcon build`'s install/ would, for every package there, without depending on colcon's shell hooks.
_ssm_root="$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")/.." && pwd)"
. "$_ssm_root/.venv/bin/activate"
for _ssm_pkg in "$_ssm_root"/ros_ws/install/*/; do
  [ -d "$_ssm_pkg/share" ] || continue
  _ssm_pkg="${_ssm_pkg%/}"
  case ":${AMENT_PREFIX_PATH:-}:" in *":$_ssm_pkg:"*) ;; *) export AMENT_PREFIX_PATH="$_ssm_pkg${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}";; esac
  case ":${LD_LIBRARY_PATH:-}:" in *":$_ssm_pkg/lib:"*) ;; *) export LD_LIBRARY_PATH="$_ssm_pkg/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}";; esac
  for _ssm_sp in "$_ssm_pkg"/lib/python3*/site-packages; do
    [ -d "$_ssm_sp" ] || continue
    case ":${PYTHONPATH:-}:" in *":$_ssm_sp:"*) ;; *) export PYTHONPATH="$_ssm_sp${PYTHONPATH:+:$PYTHONPATH}";; esac
  done
done
case ":${AMENT_PREFIX_PATH:-}:" in *":$VIRTUAL_ENV:"*) ;; *) export AMENT_PREFIX_PATH="${AMENT_PREFIX_PATH:+$AMENT_PREFIX_PATH:}$VIRTUAL_ENV";; esac
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
# Fast DDS transports that carry whole sweeps through shared memory (the file says why); a profile already set wins.
export FASTRTPS_DEFAULT_PROFILES_FILE="${FASTRTPS_DEFAULT_PROFILES_FILE:-$_ssm_root/config/fastdds/sensor_transport.xml}"
# The workspace's node executables (ros2 run selfsup_motion_ros <node>) are setuptools develop wrappers that import
# pkg_resources, which warns on every start; only that warning is silenced.
case ",${PYTHONWARNINGS:-}," in *"pkg_resources is deprecated"*) ;; *) export PYTHONWARNINGS="${PYTHONWARNINGS:+$PYTHONWARNINGS,}ignore:pkg_resources is deprecated as an API:DeprecationWarning";; esac
unset _ssm_root _ssm_pkg _ssm_sp
