#!/usr/bin/env bash
# The main job, on a fresh machine: set up, bring up the system on the simulated motor, run one
# experiment with a magnet-load fault switched on mid-run, record it to a rosbag2 MCAP bag and
# write its evaluation under out/demo/.
#
#   bash scripts/demo.sh            # lock-step (sim time; reproducible, compared with the simulator)
#   DEMO_MODE=realtime bash scripts/demo.sh   # driver on its 1 kHz wall-clock timer instead
#
# Steps: scripts/setup_env.sh; driver (sim backend), controller (retuned gains) and eta_monitor
# as background processes in their own process groups; `experiment` against them: ADFTSMC-2,
# set point 1200 rpm at t = 0, fault.eta 0.8 at t = 1 s, 3 s, recorded by its in-process
# recorder; `analyze --sim`: metrics table (CSV, markdown), figures, simulator side by side.
# Every process started here is stopped on exit, also on Ctrl-C or an error.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
mode=${DEMO_MODE:-lockstep}
out="$root/out/demo"

echo "demo: setting up (scripts/setup_env.sh) ..."
bash scripts/setup_env.sh
# shellcheck disable=SC1091
source scripts/activate.sh
set +u
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
unset ROS_LOCALHOST_ONLY
# A domain of our own unless the caller chose one.
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-101}  # 0-101 are the safe ids; the tests use 1-100

mkdir -p "$out/logs"
rm -rf "$out/bag"
pids=()
cleanup() {
  local pid
  for pid in "${pids[@]}"; do kill -INT -- "-$pid" 2>/dev/null || true; done
  for _ in 1 2 3 4 5 6 7 8 9 10; do
    local alive=0
    for pid in "${pids[@]}"; do kill -0 "$pid" 2>/dev/null && alive=1; done
    [ "$alive" = 0 ] && break
    sleep 0.5
  done
  for pid in "${pids[@]}"; do kill -KILL -- "-$pid" 2>/dev/null || true; done
}
trap cleanup EXIT
trap 'exit 130' INT TERM

start() {  # start <name> <args...>: an installed node in its own process group, log in out/demo/logs
  local name=$1; shift
  setsid "$name" "$@" > "$out/logs/$name.log" 2>&1 < /dev/null &
  pids+=($!)
}

lockstep=true
[ "$mode" = realtime ] && lockstep=false
echo "demo: bringing up driver (sim, lockstep=$lockstep), controller (retuned gains), eta_monitor (ROS_DOMAIN_ID=$ROS_DOMAIN_ID)"
start driver --ros-args -p backend:=sim -p lockstep:=$lockstep -p rate_hz:=1000.0
start controller --ros-args -p gain_set:=retuned
start eta_monitor --ros-args -p rate_hz:=1000.0

echo "demo: experiment: adftsmc2, 1200 rpm, fault.eta 0.8 at t = 1 s, 3 s; recording to $out/bag"
experiment --law adftsmc2 --gain-set retuned --setpoint 1200 --eta 0.8 --eta-at 1.0 --duration 3 -o "$out/bag"

cleanup
pids=()
echo "demo: evaluating"
analyze "$out/bag" -o "$out" --sim

echo
echo "demo: done. Open:"
echo "  $out/metrics.md            metrics of the run (and the simulator's, and the thesis's reported values)"
echo "  $out/metrics.csv"
echo "  $out/figures/bag.png       speed vs reference, control, surface, phase portrait, eta_hat (recorded vs simulated)"
echo "  $out/bag/                  the rosbag2 MCAP bag (ros2 bag info / Foxglove can open it)"
