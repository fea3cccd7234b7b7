#!/usr/bin/env bash
# Three "machines" on one Linux host: network namespaces joined by veth pairs.
#
#   <P>hub   the ground station: router (router-0) + sim + recorder
#   <P>a     agent host A (also the second router, router-1, for the router-loss drill)
#   <P>b     agent host B
#
#            198.18.1.1 ---- veth ---- 198.18.1.2
#      hub                                          a
#            198.18.2.1 --+          +- 198.18.3.1
#                        veth      veth
#                         +-- b ---+
#                  198.18.2.2      198.18.3.2
#
# Addresses are in 198.18.0.0/15, the range set aside for network benchmarks (RFC 2544). The
# namespaces have no link to the host's own network: nothing sent in them can leave them.
#
# Usage (as root, or with CAP_NET_ADMIN + CAP_SYS_ADMIN):
#   deploy/netns/recipe.sh up [--delay 50ms] [--loss 1%]   create (and shape the links with tc netem)
#   deploy/netns/recipe.sh down                            remove everything this recipe made
#   deploy/netns/recipe.sh status                          list namespaces, addresses, qdiscs
#   deploy/netns/recipe.sh exec hub|a|b CMD...             run CMD inside a namespace
#   deploy/netns/recipe.sh shape [--delay 50ms] [--loss 1%]  (re)shape the links of a running recipe
#   deploy/netns/recipe.sh netem-check                     exit 0 if this kernel has tc netem
# FLOCKZ_NETNS_PREFIX (default "fz") prefixes every name, so runs and tests never collide.
set -euo pipefail

P="${FLOCKZ_NETNS_PREFIX:-fz}"
HUB="${P}hub"
A="${P}a"
B="${P}b"

die() { echo "recipe.sh: $*" >&2; exit 1; }

ns_name() {
    case "$1" in
        hub) echo "$HUB" ;;
        a) echo "$A" ;;
        b) echo "$B" ;;
        *) die "unknown namespace '$1' (hub, a or b)" ;;
    esac
}

# link NS1 IF1 ADDR1 NS2 IF2 ADDR2: a veth pair with one end in each namespace.
link() {
    local ns1=$1 if1=$2 addr1=$3 ns2=$4 if2=$5 addr2=$6
    ip link add "$if1" netns "$ns1" type veth peer name "$if2" netns "$ns2"
    ip -n "$ns1" addr add "$addr1" dev "$if1"
    ip -n "$ns2" addr add "$addr2" dev "$if2"
    ip -n "$ns1" link set "$if1" up
    ip -n "$ns2" link set "$if2" up
}

shape() {
    local delay=${1:-} loss=${2:-}
    local args=()
    [[ -n "$delay" ]] && args+=(delay "$delay")
    [[ -n "$loss" ]] && args+=(loss "$loss")
    [[ ${#args[@]} -eq 0 ]] && return 0
    local ns ifname
    for pair in "$HUB:${P}-ha" "$HUB:${P}-hb" "$A:${P}-ah" "$A:${P}-ab" "$B:${P}-bh" "$B:${P}-ba"; do
        ns=${pair%%:*}
        ifname=${pair#*:}
        if ! ip netns exec "$ns" tc qdisc replace dev "$ifname" root netem "${args[@]}" 2>/dev/null; then
            echo "recipe.sh: tc netem is not available in this kernel: links keep no delay or loss" >&2
            return 0
        fi
    done
    echo "links shaped: ${args[*]} (each direction)"
}

# parse_shape ARGS...: sets DELAY and LOSS from --delay/--loss.
parse_shape() {
    DELAY=""
    LOSS=""
    while [[ $# -gt 0 ]]; do
        case "$1" in
            --delay) DELAY=$2; shift 2 ;;
            --loss) LOSS=$2; shift 2 ;;
            *) die "unknown option $1" ;;
        esac
    done
}

up() {
    parse_shape "$@"
    for ns in "$HUB" "$A" "$B"; do
        ip netns add "$ns"
        ip -n "$ns" link set lo up
    done
    link "$HUB" "${P}-ha" 198.18.1.1/24 "$A" "${P}-ah" 198.18.1.2/24
    link "$HUB" "${P}-hb" 198.18.2.1/24 "$B" "${P}-bh" 198.18.2.2/24
    link "$A" "${P}-ab" 198.18.3.1/24 "$B" "${P}-ba" 198.18.3.2/24
    shape "$DELAY" "$LOSS"
    cat <<EOF
namespaces up: $HUB (198.18.1.1, 198.18.2.1)  $A (198.18.1.2, 198.18.3.1)  $B (198.18.2.2, 198.18.3.2)
router-0 in $HUB:  clients in $A dial 198.18.1.1, clients in $B dial 198.18.2.1
router-1 in $A:    clients in $HUB dial 198.18.1.2, clients in $B dial 198.18.3.1
EOF
}

down() {
    # Deleting a namespace deletes its veth ends, and with them their peers.
    local ns
    for ns in "$HUB" "$A" "$B"; do
        if ip netns list | grep -qw "^$ns"; then
            # Anything still running in it would keep its sockets; end it first.
            local pids
            pids=$(ip netns pids "$ns" 2>/dev/null || true)
            if [[ -n "$pids" ]]; then
                # shellcheck disable=SC2086
                kill $pids 2>/dev/null || true
                sleep 0.5
                # shellcheck disable=SC2086
                kill -9 $pids 2>/dev/null || true
            fi
            ip netns del "$ns"
        fi
    done
}

status() {
    local ns
    for ns in "$HUB" "$A" "$B"; do
        echo "== $ns"
        if ip netns list | grep -qw "^$ns"; then
            ip -n "$ns" -br addr
            ip netns exec "$ns" tc qdisc show | grep -v "qdisc noqueue" || true
        else
            echo "(absent)"
        fi
    done
}

netem_check() {
    local ns="${P}netem"
    ip netns add "$ns" || return 2
    local rc=0
    ip -n "$ns" link set lo up
    ip netns exec "$ns" tc qdisc add dev lo root netem delay 1ms 2>/dev/null || rc=1
    ip netns del "$ns"
    return $rc
}

cmd=${1:-}
[[ -n "$cmd" ]] || die "usage: recipe.sh up|down|status|shape|exec NS CMD...|netem-check"
shift
case "$cmd" in
    up) up "$@" ;;
    down) down ;;
    status) status ;;
    exec)
        [[ $# -ge 2 ]] || die "usage: recipe.sh exec hub|a|b CMD..."
        ns=$(ns_name "$1")
        shift
        exec ip netns exec "$ns" "$@"
        ;;
    shape)
        parse_shape "$@"
        shape "$DELAY" "$LOSS"
        ;;
    netem-check) netem_check ;;
    *) die "unknown command $cmd" ;;
esac
