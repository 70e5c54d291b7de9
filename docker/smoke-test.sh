#!/usr/bin/env bash
# Build and run the Docker deployment for real, check its result, tear everything down.
#
#   docker/smoke-test.sh            (from anywhere; needs root or a running Docker engine)
#
# 1. A Docker engine: the running one, else `dockerd` started here as root, its data, state
#    and socket in this run's own folder (nothing left in /var/lib/docker or /run; its
#    pid is recorded and it is stopped by that pid at the end). None to be had: exit 77.
# 2. The base image: $BASE_IMAGE (default python:3.11-slim) if present or pullable, else
#    made here: debootstrap of Debian bookworm with python3, python3-venv, python3-pip piped
#    into `docker import` (about a minute).
# 3. The project image, built with host networking and the host's CA bundle for pip.
# 4. docker/compose.yaml: the router (eclipse/zenoh if it can be pulled, else the project's
#    `mfrl-sim router` via docker/compose.router-local.yaml), sim-low, two sim-high replicas,
#    the learner; waits for the learner's result.
#    Every container authenticates with a secret file made for this run (mode 0600, owned by
#    the containers' uid 1000), mounted into each; the router refuses everything else.
#    The learner runs two trajectories at once (--workers 2): the less used replica must serve at
#    least 30% of the other's calls.
# 5. The result must equal the in-process run of examples/gridworld-mf.toml (same seed and
#    workers), run in a container of the same image (no Python of the host is used, no .venv needed).
# Everything it made (containers, network, images, the base rootfs, the secret, dockerd - and,
# if it started dockerd, its folders and mounts, the docker0 bridge, the firewall tables,
# chains and policies dockerd set, the folders it makes in /run) is removed at the end, whatever
# happened. Exit 0 only if all of that held.
#
#   RECORD=docs/results/docker-smoke.md docker/smoke-test.sh
# also writes what this run did (every step with its time, the engine's and compose's versions,
# the replicas' calls, the comparison, what was left after the clean-up) to that file, which
# docs/docker.md includes: the page's figures come from the last recorded run, never retyped.
set -euo pipefail

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$REPO"
TAG="smoke-$$"
PROJECT="mfrl-smoke-$$"
IMAGE="mfrl-falsify:$TAG"
LOCAL_BASE="mfrl-base:bookworm-$TAG"
WORK="$(mktemp -d /tmp/mfrl-smoke.XXXXXX)"
DOCKERD_PID=""
HAD_DOCKER0=""
MADE_RUN_DIRS=()  # /run/docker (its plugins folder), /run/containerd (the shims'): where dockerd makes them whatever its roots
MADE_BASE=""
COMPOSE_FILES=(-f docker/compose.yaml)
START=$(date +%s)

log() {
    echo "smoke-test [$(( $(date +%s) - START )) s]: $*" >&2
    [ -d "$WORK" ] && echo "- [$(( $(date +%s) - START )) s] $*" >>"$WORK/steps.md"
    return 0
}
RECORD="${RECORD:-}"
[ -z "$RECORD" ] || RECORD="$(cd "$(dirname "$RECORD")" && pwd)/$(basename "$RECORD")"
# what exists before this run that a dockerd started here would make: the record says what is left after
LEFT_PATHS=(/run/docker /run/containerd /var/lib/docker /sys/class/net/docker0)
BEFORE=()
for f in "${LEFT_PATHS[@]}"; do if [ -e "$f" ]; then BEFORE+=("$f"); fi; done
write_record() {  # $1: the exit status; called by cleanup after everything it made is gone
    local rc=$1 f was now
    {
        echo "# Docker smoke test: the last recorded run"
        echo
        echo "Written by \`RECORD=docs/results/docker-smoke.md docker/smoke-test.sh\` on $(date -u '+%Y-%m-%d %H:%M UTC'),"
        echo "commit $(git -C "$REPO" rev-parse --short HEAD 2>/dev/null || echo unknown)$(git -C "$REPO" diff --quiet 2>/dev/null || echo ' (with uncommitted changes)'),"
        echo "$(nproc) cores, load average $(cut -d' ' -f1-3 /proc/loadavg) at the end. Exit status $rc, in $(( $(date +%s) - START )) s."
        echo
        echo "Steps (seconds since the start):"
        echo
        cat "$WORK/steps.md" 2>/dev/null
        if [ -s "$WORK/list.txt" ]; then
            echo
            echo "The high-fidelity replicas as \`mfrl-sim list\` showed them after the learner's run:"
            echo
            echo '```'
            cat "$WORK/list.txt"
            echo '```'
        fi
        echo
        echo "Left after the clean-up (compared with before the run):"
        echo
        for f in "${LEFT_PATHS[@]}"; do
            was=absent; now=absent
            for b in "${BEFORE[@]}"; do [ "$b" = "$f" ] && was=present; done
            [ -e "$f" ] && now=present
            echo "- \`$f\`: $now (before: $was)"
        done
    } >"$RECORD.tmp" && mv "$RECORD.tmp" "$RECORD"
    echo "smoke-test: wrote $RECORD" >&2
}

if command -v docker-compose >/dev/null 2>&1; then COMPOSE=(docker-compose)
elif docker compose version >/dev/null 2>&1; then COMPOSE=(docker compose)
else COMPOSE=(); fi

cleanup() {
    local rc=$?
    set +e
    if [ ${#COMPOSE[@]} -gt 0 ] && [ -n "${COMPOSE_UP:-}" ]; then
        MFRL_IMAGE="$IMAGE" MFRL_RESULTS="$WORK/results" MFRL_ROUTER_PORT="${ROUTER_PORT:-7447}" \
            MFRL_SECRET="$WORK/secret" "${COMPOSE[@]}" -p "$PROJECT" "${COMPOSE_FILES[@]}" down --volumes --remove-orphans >/dev/null 2>&1
    fi
    if [ -n "${IMAGE_BUILT:-}" ]; then docker rmi -f "$IMAGE" >/dev/null 2>&1; fi
    if [ -n "$MADE_BASE" ]; then docker rmi -f "$LOCAL_BASE" >/dev/null 2>&1; fi
    docker image prune -f --filter "label=mfrl-smoke=$TAG" >/dev/null 2>&1
    if docker info >/dev/null 2>&1; then
        log "after the clean-up the engine holds $(docker ps -aq --filter "label=com.docker.compose.project=$PROJECT" | wc -l) containers and $(docker images -q --filter "label=mfrl-smoke=$TAG" | wc -l) images of this run"
    fi
    rm -f "$REPO/docker/certs/host-ca.crt"
    if [ -n "$DOCKERD_PID" ]; then
        kill "$DOCKERD_PID" 2>/dev/null
        for _ in $(seq 1 30); do kill -0 "$DOCKERD_PID" 2>/dev/null || break; sleep 1; done
        kill -9 "$DOCKERD_PID" 2>/dev/null
        log "stopped dockerd (pid $DOCKERD_PID)"
        restore_network
        # the mounts it left in its folder (its network namespaces), innermost first; containerd's shims' folder
        awk -v w="$WORK/" 'index($2, w) == 1 {print $2}' /proc/self/mounts | sort -r | while read -r m; do
            umount "$m" || umount -l "$m"
        done
        for d in "${MADE_RUN_DIRS[@]}"; do rm -rf "$d"; done
    fi
    log "done, exit $rc"
    if [ -n "$RECORD" ]; then write_record "$rc"; fi
    rm -rf "$WORK"
    exit $rc
}
# The firewall as it was before dockerd started (iptables-save of every table), and whether
# docker0 existed: a dockerd started here leaves both changed when it stops.
save_network() {
    for tool in iptables ip6tables; do
        if command -v "$tool-save" >/dev/null 2>&1; then "$tool-save" >"$WORK/$tool.before" 2>/dev/null || true; fi
    done
    if command -v nft >/dev/null 2>&1; then nft list tables >"$WORK/nft-tables.before" 2>/dev/null || true; fi
    if ip link show docker0 >/dev/null 2>&1; then HAD_DOCKER0=1; fi
    for d in /run/docker /run/containerd; do [ -e "$d" ] || MADE_RUN_DIRS+=("$d"); done
}
restore_network() {
    local tool table chain family name
    for tool in iptables ip6tables; do
        [ -f "$WORK/$tool.before" ] && command -v "$tool-restore" >/dev/null 2>&1 || continue
        # a table dockerd brought in (restore only rewrites the saved ones): emptied, its chains'
        # policies back to ACCEPT, as a table that does not exist behaves (dockerd sets FORWARD to DROP)
        for table in $("$tool-save" 2>/dev/null | sed -n 's/^\*//p'); do
            grep -qx "\*$table" "$WORK/$tool.before" && continue
            "$tool" -t "$table" -F 2>/dev/null; "$tool" -t "$table" -X 2>/dev/null
            for chain in $("$tool" -t "$table" -S 2>/dev/null | sed -n 's/^-P \([^ ]*\) .*/\1/p'); do
                "$tool" -t "$table" -P "$chain" ACCEPT 2>/dev/null
            done
        done
        "$tool-restore" <"$WORK/$tool.before" 2>/dev/null && log "$tool: the rules of before dockerd restored"
    done
    # iptables over nf_tables: the tables themselves, where there were none before
    if [ -f "$WORK/nft-tables.before" ]; then
        nft list tables 2>/dev/null | while read -r _ family name; do
            grep -qx "table $family $name" "$WORK/nft-tables.before" && continue
            nft delete table "$family" "$name" && log "removed the nftables table $family $name dockerd made"
        done
    fi
    if [ -z "$HAD_DOCKER0" ] && ip link show docker0 >/dev/null 2>&1; then
        ip link delete docker0 && log "removed the docker0 bridge dockerd made"
    fi
}
trap cleanup EXIT
trap 'exit 130' INT TERM

# -- 1. a Docker engine -----------------------------------------------------------------
if ! command -v docker >/dev/null 2>&1; then
    echo "smoke-test: no docker command (install docker.io); skipped" >&2; exit 77
fi
if ! docker info >/dev/null 2>&1; then
    if [ "$(id -u)" != 0 ] || ! command -v dockerd >/dev/null 2>&1; then
        echo "smoke-test: no Docker engine is running and none can be started here (needs root and dockerd); skipped" >&2
        exit 77
    fi
    save_network
    mkdir -p "$WORK/docker"
    export DOCKER_HOST="unix://$WORK/docker/docker.sock"  # this engine only, for every docker command below
    dockerd --data-root "$WORK/docker/data" --exec-root "$WORK/docker/exec" --pidfile "$WORK/docker/dockerd.pid" \
        --host "$DOCKER_HOST" >"$WORK/dockerd.log" 2>&1 &
    DOCKERD_PID=$!
    log "started dockerd, pid $DOCKERD_PID (log $WORK/dockerd.log)"
    for _ in $(seq 1 60); do docker info >/dev/null 2>&1 && break; sleep 1; done
    if ! docker info >/dev/null 2>&1; then
        echo "smoke-test: dockerd did not come up:" >&2; tail -20 "$WORK/dockerd.log" >&2; exit 77
    fi
fi
if [ ${#COMPOSE[@]} -eq 0 ]; then
    echo "smoke-test: neither docker-compose nor the docker compose plugin is installed; skipped" >&2; exit 77
fi
log "$(docker version --format 'Docker engine {{.Server.Version}}' 2>/dev/null), $("${COMPOSE[@]}" version --short 2>/dev/null | sed 's/^/compose /')"

# -- 2. the base image ------------------------------------------------------------------
BASE_IMAGE="${BASE_IMAGE:-python:3.11-slim}"
if docker image inspect "$BASE_IMAGE" >/dev/null 2>&1 || timeout 60 docker pull "$BASE_IMAGE" >/dev/null 2>&1; then
    log "base image $BASE_IMAGE"
else
    command -v debootstrap >/dev/null 2>&1 || { echo "smoke-test: $BASE_IMAGE cannot be pulled and debootstrap is missing (apt-get install debootstrap)" >&2; exit 1; }
    log "$BASE_IMAGE cannot be pulled: debootstrap of Debian bookworm"
    debootstrap --variant=minbase --include=python3,python3-venv,python3-pip,ca-certificates \
        bookworm "$WORK/rootfs" http://deb.debian.org/debian >"$WORK/debootstrap.log" 2>&1 \
        || { tail -20 "$WORK/debootstrap.log" >&2; exit 1; }
    tar -C "$WORK/rootfs" -c . | docker import - "$LOCAL_BASE" >/dev/null
    MADE_BASE=1
    rm -rf "$WORK/rootfs"
    BASE_IMAGE="$LOCAL_BASE"
    log "base image $BASE_IMAGE made"
fi

# -- 3. the project image ---------------------------------------------------------------
cp /etc/ssl/certs/ca-certificates.crt "$REPO/docker/certs/host-ca.crt" 2>/dev/null || true
IMAGE_BUILT=1
docker build --network host --label "mfrl-smoke=$TAG" --build-arg "BASE_IMAGE=$BASE_IMAGE" \
    -f docker/Dockerfile -t "$IMAGE" . >"$WORK/build.log" 2>&1 || { tail -30 "$WORK/build.log" >&2; exit 1; }
rm -f "$REPO/docker/certs/host-ca.crt"
log "built $IMAGE"

# -- 4. the deployment ------------------------------------------------------------------
if ! timeout 60 docker pull eclipse/zenoh:1.10.2 >/dev/null 2>&1; then
    COMPOSE_FILES+=(-f docker/compose.router-local.yaml)
    log "eclipse/zenoh cannot be pulled: the router is the project's mfrl-sim router"
fi
mkdir -p "$WORK/results" && chmod 777 "$WORK/results"
# the deployment's secret: one USER:PASSWORD line (protocol/secret.py's format), for the containers' user
( umask 077 && printf 'mfrl:%s\n' "$(od -An -tx1 -N32 /dev/urandom | tr -d ' \n')" >"$WORK/secret" )
chown 1000:1000 "$WORK/secret" 2>/dev/null || true
ROUTER_PORT=""
for p in $(seq 20000 20 60000 | shuf -n 50); do  # a free loopback port, without any Python of the host
    if ! (exec 3<>"/dev/tcp/127.0.0.1/$p") 2>/dev/null; then ROUTER_PORT=$p; break; fi
done
[ -n "$ROUTER_PORT" ] || { echo "smoke-test: no free port on 127.0.0.1" >&2; exit 1; }
export MFRL_IMAGE="$IMAGE" MFRL_RESULTS="$WORK/results" MFRL_ROUTER_PORT="$ROUTER_PORT" MFRL_SECRET="$WORK/secret"
COMPOSE_UP=1
log "compose up (${COMPOSE_FILES[*]}, sim-high x2)"
C=("${COMPOSE[@]}" -p "$PROJECT" "${COMPOSE_FILES[@]}")
"${C[@]}" up -d --no-build --scale sim-high=2 >"$WORK/compose.log" 2>&1 || { tail -30 "$WORK/compose.log" >&2; exit 1; }
LEARNER_ID=$("${C[@]}" ps -q learner)
set +e
LEARNER_RC=$(timeout 600 docker wait "$LEARNER_ID")
set -e
"${C[@]}" logs --no-color >>"$WORK/compose.log" 2>&1 || true
if [ "${LEARNER_RC:-timeout}" != 0 ] || [ ! -s "$WORK/results/gridworld-mf-remote.json" ]; then
    echo "smoke-test: the learner exited with ${LEARNER_RC:-timeout}; compose log:" >&2; tail -40 "$WORK/compose.log" >&2; exit 1
fi
log "learner finished"
# the two high-fidelity replicas, as the learner saw them (served calls, mean latency)
"${C[@]}" run --rm --no-deps -T learner mfrl-sim list --fidelity high --mode client --connect tcp/router:7447 \
    >"$WORK/list.txt" 2>"$WORK/list.err" || true
cat "$WORK/list.txt" >&2
HIGH_ROWS=$(grep -c '^simulator  *gridworld  *high' "$WORK/list.txt" || true)
[ "$HIGH_ROWS" = 2 ] || { echo "smoke-test: expected 2 live sim-high replicas, found $HIGH_ROWS" >&2; exit 1; }
# the learner (workers = 2: two trajectories in flight) spreads its calls: the less used replica
# served at least 30% of the other's
SPREAD=$(awk '/^simulator  *gridworld  *high/ {c[n++] = $5} END {lo = c[0] < c[1] ? c[0] : c[1]; hi = c[0] < c[1] ? c[1] : c[0];
              printf "%d %d %s", lo, hi, (hi > 0 && lo >= 0.3 * hi) ? "yes" : "no"}' "$WORK/list.txt")
log "the replicas served $(echo "$SPREAD" | cut -d' ' -f2) and $(echo "$SPREAD" | cut -d' ' -f1) calls"
[ "${SPREAD##* }" = yes ] || { echo "smoke-test: the less used replica served under 30% of the other's calls ($SPREAD)" >&2; exit 1; }

# -- 5. the same result as in-process, in a container of the same image --------------------
docker run --rm --network none -v "$WORK/results:/results" "$IMAGE" \
    mfrl-learner run examples/gridworld-mf.toml --quiet --no-auth --workers 2 --json /results/local.json >/dev/null
docker run --rm -i --network none -v "$WORK/results:/results:ro" "$IMAGE" \
    python - /results/gridworld-mf-remote.json /results/local.json >"$WORK/compare.txt" <<'EOF'
import json, sys
remote, local = (json.load(open(p)) for p in sys.argv[1:3])
keys = ("samples", "plausibility_samples", "reproduction_samples", "failures", "scenarios",
        "first_failure_high_fidelity_samples", "first_failure_iteration", "initial_state", "log", "iterations", "seed")
missing = sorted({k for k in keys for r in (remote, local) if k not in r})
if missing:
    sys.exit(f"smoke-test: the results lack {missing} (the result format changed: update this list)")
bad = [k for k in keys if remote[k] != local[k]]
if bad:
    sys.exit(f"smoke-test: the Docker result differs from the in-process run in {bad}")
print(f"smoke-test: the Docker result equals the in-process run ({remote['iterations']} iterations, "
      f"samples {remote['samples']}, {len(remote['failures'])} confirmed failures, "
      f"{len(remote['scenarios'])} failure scenarios)")
EOF
cat "$WORK/compare.txt" >&2
log "$(sed 's/^smoke-test: //' "$WORK/compare.txt")"
log "all checks held"
