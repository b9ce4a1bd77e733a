# Source me: the environment the package runs in (venv, ament index, the colcon install).
_root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
export AMENT_PREFIX_PATH="$_root/.venv"
export PATH="$_root/.venv/bin:$PATH"
# shellcheck disable=SC1091
set +u; source "$_root/install/setup.bash"; set -u 2>/dev/null || true
export PATH="$_root/install/servo_fts/lib/servo_fts:$PATH"
unset _root
