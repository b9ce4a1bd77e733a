#!/usr/bin/env bash
# The whole test suite on a fresh machine: set up (venv + colcon build), lint, then pytest.
# Each run gets its own ROS_DOMAIN_ID and keeps DDS discovery on localhost.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
bash scripts/setup_env.sh
# shellcheck disable=SC1091
source scripts/activate.sh
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-$(( ($$ % 90) + 5 ))}
export MPLBACKEND=Agg
echo "ruff:"; ruff check .
python -m pytest "$@"
