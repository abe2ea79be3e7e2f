#!/usr/bin/env bash
# A robot and an operator station in two network namespaces, with an
# impaired network between them: a third namespace that runs netem-relay.
#
#   [operator ns]  op0 10.201.1.2 ── 10.201.1.1 net-op  [net ns]  net-rb 10.201.2.1 ── 10.201.2.2 rb0  [robot ns]
#   operator-station drive        netem-relay :4433 → 10.201.2.2:4433                  robot-daemon serve :4433
#
# The operator dials the relay; the relay gives the session its own socket
# towards the robot and impairs each direction (--netem-up: operator →
# robot, --netem-down: robot → operator). Kernel netem is not needed (and
# not available here); nothing is routed, the relay is the only path.
#
# Usage: deploy/netns-demo.sh [--netem-up SPEC] [--netem-down SPEC] [--seed N]
#                             [--duration S] [--scenario FILE] [--out DIR]
# Needs root (ip netns). Binaries come from $BIN_DIR (default target/release):
#   cargo build --release -p robot-daemon -p operator-station -p teleop-protocol
# Prints the operator's session report and the relay's counts; with --out DIR
# they stay in DIR (drive.json, relay.json, the logs, and `namespaces`).
# Everything is torn down on exit, failure or Ctrl-C.

set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bin_dir="${BIN_DIR:-$root/target/release}"
up="delay 40ms 5ms loss 1%"
down="delay 40ms 5ms loss 1%"
seed=1
duration=10
scenario="$root/sim-robot/scenarios/cluttered-room.toml"
out=""

usage() {
    sed -n '2,/^$/s/^# \{0,1\}//p' "${BASH_SOURCE[0]}" >&2
    exit 2
}

while [ $# -gt 0 ]; do
    case "$1" in
        --netem-up) up="${2:?--netem-up needs a spec}"; shift 2 ;;
        --netem-down) down="${2:?--netem-down needs a spec}"; shift 2 ;;
        --seed) seed="${2:?--seed needs a number}"; shift 2 ;;
        --duration) duration="${2:?--duration needs seconds}"; shift 2 ;;
        --scenario) scenario="${2:?--scenario needs a file}"; shift 2 ;;
        --out) out="${2:?--out needs a directory}"; shift 2 ;;
        -h|--help) usage ;;
        *) echo "netns-demo: unknown argument $1" >&2; usage ;;
    esac
done

for b in robot-daemon operator-station netem-relay; do
    if [ ! -x "$bin_dir/$b" ]; then
        echo "netns-demo: $bin_dir/$b is missing: run" \
            "cargo build --release -p robot-daemon -p operator-station -p teleop-protocol" \
            "(or set BIN_DIR to where the binaries are)" >&2
        exit 1
    fi
done
if [ ! -f "$scenario" ]; then
    echo "netns-demo: no scenario file $scenario" >&2
    exit 1
fi
if [ "$(id -u)" -ne 0 ]; then
    echo "netns-demo: network namespaces need root" >&2
    exit 1
fi

# Unique per run, so that runs in parallel do not clash.
ns_op="tlop-op-$$"
ns_net="tlop-net-$$"
ns_rb="tlop-rb-$$"
if [ -n "$out" ]; then
    mkdir -p "$out"
    work="$(cd "$out" && pwd)"
    keep=1
else
    work="$(mktemp -d "${TMPDIR:-/tmp}/netns-demo.XXXXXX")"
    keep=0
fi
printf '%s\n' "$ns_op" "$ns_net" "$ns_rb" > "$work/namespaces"

# Whether process $1 still runs (one that exited and awaits reaping does not).
running() {
    local state
    state="$(awk '/^State:/ { print $2 }' "/proc/$1/status" 2>/dev/null)" || return 1
    [ -n "$state" ] && [ "$state" != Z ]
}

# Stops processes "$@": SIGTERM, up to 3 s to exit, then SIGKILL; never
# waits longer, so teardown always gets to delete the namespaces.
stop_all() {
    local pid alive
    for pid in "$@"; do
        kill -TERM "$pid" 2>/dev/null || true
    done
    for _ in $(seq 30); do
        alive=0
        for pid in "$@"; do
            if running "$pid"; then
                alive=1
            fi
        done
        if [ "$alive" -eq 0 ]; then
            break
        fi
        sleep 0.1
    done
    for pid in "$@"; do
        if running "$pid"; then
            echo "netns-demo: process $pid did not stop on SIGTERM within 3 s: killing it" >&2
            kill -KILL "$pid" 2>/dev/null || true
        fi
        wait "$pid" 2>/dev/null || true
    done
}

pids=()
teardown() {
    local status=$?
    trap - EXIT
    # A second Ctrl-C or SIGTERM must not cut the teardown short.
    trap '' INT TERM
    # ${pids[@]+...}: an empty array is "unbound" to bash < 4.4 under set -u.
    stop_all ${pids[@]+"${pids[@]}"}
    for ns in "$ns_op" "$ns_net" "$ns_rb"; do
        ip netns del "$ns" 2>/dev/null || true
    done
    if [ "$keep" -eq 0 ]; then
        rm -rf "$work"
    fi
    exit "$status"
}
trap teardown EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

# Waits up to 15 s for `pattern` in `log` while process `pid` lives.
wait_for() {
    local log="$1" pattern="$2" pid="$3" what="$4"
    for _ in $(seq 150); do
        if grep -q "$pattern" "$log" 2>/dev/null; then
            return 0
        fi
        if ! kill -0 "$pid" 2>/dev/null; then
            echo "netns-demo: $what exited early; its log:" >&2
            cat "$log" >&2
            return 1
        fi
        sleep 0.1
    done
    echo "netns-demo: $what not ready after 15 s; its log:" >&2
    cat "$log" >&2
    return 1
}

echo "netns-demo: namespaces $ns_op $ns_net $ns_rb; up \"$up\", down \"$down\", seed $seed" >&2
for ns in "$ns_op" "$ns_net" "$ns_rb"; do
    ip netns add "$ns"
    ip -n "$ns" link set lo up
done
ip link add op0 netns "$ns_op" type veth peer name net-op netns "$ns_net"
ip link add rb0 netns "$ns_rb" type veth peer name net-rb netns "$ns_net"
ip -n "$ns_op" addr add 10.201.1.2/24 dev op0
ip -n "$ns_net" addr add 10.201.1.1/24 dev net-op
ip -n "$ns_net" addr add 10.201.2.1/24 dev net-rb
ip -n "$ns_rb" addr add 10.201.2.2/24 dev rb0
ip -n "$ns_op" link set op0 up
ip -n "$ns_net" link set net-op up
ip -n "$ns_net" link set net-rb up
ip -n "$ns_rb" link set rb0 up

if [ ! -f "$work/certs/ca.pem" ]; then
    "$bin_dir/robot-daemon" certs init --out "$work/certs" > /dev/null 2> "$work/certs.log"
fi

RUST_LOG=info ip netns exec "$ns_rb" "$bin_dir/robot-daemon" serve \
    --certs "$work/certs" --listen 10.201.2.2:4433 --scenario "$scenario" \
    > "$work/robot.json" 2> "$work/robot.log" &
robot_pid=$!
pids+=("$robot_pid")

RUST_LOG=info ip netns exec "$ns_net" "$bin_dir/netem-relay" \
    --listen 10.201.1.1:4433 --upstream 10.201.2.2:4433 \
    --up "$up" --down "$down" --seed "$seed" --report "$work/relay.json" \
    > /dev/null 2> "$work/relay.log" &
relay_pid=$!
pids+=("$relay_pid")

wait_for "$work/robot.log" "listening for operator stations" "$robot_pid" "robot-daemon"
wait_for "$work/relay.log" "relaying" "$relay_pid" "netem-relay"

# In the background so that a signal to this script tears down at once.
ip netns exec "$ns_op" "$bin_dir/operator-station" drive \
    --connect 10.201.1.1:4433 --certs "$work/certs" --name operator --robot-name robot \
    --input "route:$scenario" --time-limit-s "$duration" --quiet --report "$work/drive.json" \
    2> "$work/drive.log" &
drive_pid=$!
pids+=("$drive_pid")
drive_status=0
wait "$drive_pid" || drive_status=$?

# Stop the relay and the robot in order, so both write their reports.
stop_all "$relay_pid"
stop_all "$robot_pid"
pids=()

if [ "$drive_status" -ne 0 ] || [ ! -s "$work/drive.json" ]; then
    echo "netns-demo: operator-station drive failed ($drive_status); its log:" >&2
    cat "$work/drive.log" >&2
    echo "netns-demo: the robot's log:" >&2
    tail -n 20 "$work/robot.log" >&2
    exit 1
fi

echo "== operator-station drive report (through the relay) =="
cat "$work/drive.json"
echo
echo "== netem-relay counts =="
if [ -s "$work/relay.json" ]; then
    cat "$work/relay.json"
    echo
else
    echo "(the relay wrote no report; its log:)"
    cat "$work/relay.log"
fi
