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
# The suite SIGKILLs and SIGSTOPs nodes on purpose; Fast DDS's shared-memory transport then leaves
# zombie ports in /dev/shm, and a participant that reuses one can stop receiving (eProsima/Fast-DDS
# #5053, #3535): measured here as a restarted driver whose samples stopped reaching the controller
# after 0.4 s. The tests talk over UDP loopback; the product keeps Fast DDS's defaults.
export FASTDDS_BUILTIN_TRANSPORTS=${FASTDDS_BUILTIN_TRANSPORTS:-UDPv4}
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-$(( ($$ % 90) + 5 ))}
export MPLBACKEND=Agg
echo "ruff:"; ruff check .
python -m pytest "$@"
