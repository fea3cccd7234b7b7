#!/usr/bin/env bash
# The three-machine walkthrough of deploy/README.md, reproduced on one Linux host.
#
#   hub (ground station): flockz router + flockz sim-node + flockz record
#   a   (agent host A):   flockz agent 0 and 1, dialling the router at 198.18.1.1
#   b   (agent host B):   flockz agent 2 and 3, dialling the router at 198.18.2.1
#
# Every link is mutual TLS with the swarm CA, and the router enforces the access rules. The
# steps are the ones an operator runs on three real machines (see deploy/README.md), each
# prefixed here by `recipe.sh exec <host>`.
#
# Usage (as root): deploy/netns/walkthrough.sh [WORKDIR]
# Environment: FLOCKZ_NETNS_PREFIX (namespace names), FLOCKZ_SCENARIO (default demo),
#   FLOCKZ_DURATION (seconds, default 20), FLOCKZ_CLOCK (lockstep or realtime, default lockstep),
#   PYTHON (default python3). Leaves WORKDIR/run.mcap, WORKDIR/result.npz and the logs.
set -euo pipefail

HERE=$(cd "$(dirname "$0")" && pwd)
WORK=${1:-$(mktemp -d -t flockz-walkthrough.XXXXXX)}
mkdir -p "$WORK/logs"
SWARM=walk
AGENTS=4
SCENARIO=${FLOCKZ_SCENARIO:-demo}
DURATION=${FLOCKZ_DURATION:-20}
CLOCK=${FLOCKZ_CLOCK:-lockstep}
PY=${PYTHON:-python3}
FLOCKZ=("$PY" -m flockz)
PIDS=()

on() {  # on HOST CMD...: run CMD in the namespace of HOST
    "$HERE/recipe.sh" exec "$@"
}

start_on() {  # start_on HOST LOG CMD...: run CMD in the background there; its pid in LAST
    local host=$1 log=$2
    shift 2
    # exec all the way down (subshell -> recipe.sh -> ip netns exec -> CMD), so that the pid is
    # CMD's own and a signal sent to it reaches the process itself.
    (exec "$HERE/recipe.sh" exec "$host" "$@") >"$log" 2>&1 &
    LAST=$!
    PIDS+=("$LAST")
}

cleanup() {
    local pid
    for pid in "${PIDS[@]}"; do
        kill "$pid" 2>/dev/null || true
    done
    sleep 0.5
    for pid in "${PIDS[@]}"; do
        kill -9 "$pid" 2>/dev/null || true
    done
    "$HERE/recipe.sh" down
}
trap cleanup EXIT

wait_for_line() {  # wait_for_line FILE TEXT SECONDS
    local deadline=$((SECONDS + $3))
    until grep -q "$2" "$1" 2>/dev/null; do
        if ((SECONDS > deadline)); then
            echo "walkthrough: '$2' never appeared in $1:" >&2
            cat "$1" >&2 || true
            return 1
        fi
        sleep 0.1
    done
}

echo "== the machines: three namespaces joined by veth pairs"
"$HERE/recipe.sh" up

echo "== on the operator's machine: the swarm CA and one certificate per node"
"${FLOCKZ[@]}" certs init "$WORK/pki" --swarm "$SWARM"
for i in $(seq 0 $((AGENTS - 1))); do
    "${FLOCKZ[@]}" certs issue "$WORK/pki" agent "$i" >/dev/null
done
"${FLOCKZ[@]}" certs issue "$WORK/pki" sim >/dev/null
"${FLOCKZ[@]}" certs issue "$WORK/pki" recorder >/dev/null
"${FLOCKZ[@]}" certs issue "$WORK/pki" viewer >/dev/null
# The router's certificate names every address its clients dial.
"${FLOCKZ[@]}" certs issue "$WORK/pki" router --host 198.18.1.1 --host 198.18.2.1 >/dev/null

echo "== the Zenoh configs: host A and the hub dial 198.18.1.1, host B dials 198.18.2.1"
"${FLOCKZ[@]}" certs configs "$WORK/pki" --agents "$AGENTS" --connect tls/198.18.1.1:7447 --out "$WORK/hub" >/dev/null
"${FLOCKZ[@]}" certs configs "$WORK/pki" --agents "$AGENTS" --connect tls/198.18.2.1:7447 --out "$WORK/hostb" >/dev/null

echo "== hub: the router"
start_on hub "$WORK/logs/router.log" "${FLOCKZ[@]}" router --zenoh-config "$WORK/hub/router.json5"
wait_for_line "$WORK/logs/router.log" "listening on" 60

echo "== hub: the recorder"
start_on hub "$WORK/logs/recorder.log" "${FLOCKZ[@]}" record "$WORK/run.mcap" --swarm "$SWARM" --seed 1 \
    --n-agents "$AGENTS" --zenoh-config "$WORK/hub/recorder.json5"
RECORDER=$LAST
deadline=$((SECONDS + 60))
until [[ -s "$WORK/run.mcap" ]]; do
    ((SECONDS < deadline)) || { echo "walkthrough: the recorder did not start" >&2; cat "$WORK/logs/recorder.log" >&2; exit 1; }
    sleep 0.1
done

echo "== hosts A and B: two agents each"
for i in 0 1; do
    start_on a "$WORK/logs/agent-$i.log" "${FLOCKZ[@]}" agent --swarm "$SWARM" --id "$i" --quiet \
        --zenoh-config "$WORK/hub/agent-$i.json5"
done
for i in 2 3; do
    start_on b "$WORK/logs/agent-$i.log" "${FLOCKZ[@]}" agent --swarm "$SWARM" --id "$i" --quiet \
        --zenoh-config "$WORK/hostb/agent-$i.json5"
done

echo "== hub: the sim flies $SCENARIO ($CLOCK clock, $DURATION s) once the agents are alive"
on hub "${FLOCKZ[@]}" sim-node "$SCENARIO" --agents "$AGENTS" --duration "$DURATION" --seed 1 \
    --swarm "$SWARM" --clock "$CLOCK" --result "$WORK/result.npz" --quiet \
    --zenoh-config "$WORK/hub/sim.json5" >"$WORK/logs/sim.log" 2>&1 || {
    echo "walkthrough: the sim failed:" >&2
    tail -20 "$WORK/logs/sim.log" >&2
    exit 1
}

echo "== done: the recorder closes its file"
kill -INT "$RECORDER"
wait "$RECORDER" || true
"${FLOCKZ[@]}" analyze "$WORK/run.mcap" --out "$WORK/run" >"$WORK/analysis.txt" 2>&1 || true
echo "walkthrough: ok; log $WORK/run.mcap, result $WORK/result.npz, analysis $WORK/analysis.txt"
