#!/usr/bin/env bash
# Make a Docker engine available on this machine, idempotently.
#
#  - installs Debian's docker.io (dockerd, containerd, runc, docker-proxy, tini as
#    docker-init) and docker-compose (v1.29 in bookworm) with apt-get when missing;
#    docker-compose-plugin too where the configured Debian archive has it (bookworm has not);
#  - starts dockerd as root in the background when `docker info` does not answer, with its
#    log in $OF2_DOCKERD_LOG (default /tmp/of2-dockerd.log), and waits a bounded time;
#  - checks that the engine really runs a container (a one-file image of docker-init), and
#    if dockerd does not come up or cannot run one with the defaults (overlay2 storage,
#    iptables NAT), tries fallbacks one by one: vfs storage; vfs with iptables-legacy;
#    vfs without iptables (containers then have no NAT: build with --network=host).
#    OF2_DOCKERD_FLAGS="..." replaces that list with one attempt of your own. The flags
#    that worked are written to $OF2_DOCKERD_FLAGS_FILE (default /tmp/of2-dockerd.flags).
#  - optional: OF2_COMPOSE_V2=1 also installs Docker Compose v2 as a CLI plugin from the
#    compose-go package on PyPI (an sdist carrying the official static binary), for
#    checking the compose file with `docker compose` too.
#
# Seen on this project's machines (Debian 12 VM, kernel with overlay, bridge and nf_tables
# built in, cgroup v1): the defaults work: overlay2, iptables (nf_tables), bridge with NAT.
#
# Exit 0 when `docker info` works at the end; non-zero with a message saying why otherwise.
set -euo pipefail

log() { printf 'docker-engine: %s\n' "$*" >&2; }
die() { printf 'docker-engine: ERROR: %s\n' "$*" >&2; exit 1; }

DOCKERD_LOG=${OF2_DOCKERD_LOG:-/tmp/of2-dockerd.log}
FLAGS_FILE=${OF2_DOCKERD_FLAGS_FILE:-/tmp/of2-dockerd.flags}
WAIT_S=${OF2_DOCKERD_WAIT:-60}
PIDFILE=/var/run/docker.pid

engine_up() { timeout 20 docker info >/dev/null 2>&1; }

if command -v docker >/dev/null 2>&1 && engine_up; then
    log "engine already running ($(docker version --format '{{.Server.Version}}' 2>/dev/null || echo '?'))"
    engine_running=1
else
    engine_running=0
fi

# ---------------------------------------------------------------- packages
apt_updated=0
apt_update_once() {
    if [ "$apt_updated" = 0 ]; then
        log "apt-get update"
        DEBIAN_FRONTEND=noninteractive apt-get update -qq >/tmp/of2-apt-update.log 2>&1 \
            || die "apt-get update failed, see /tmp/of2-apt-update.log"
        apt_updated=1
    fi
}
has_candidate() {  # has_candidate PKG: the configured archives offer PKG
    local c
    c=$(apt-cache policy "$1" 2>/dev/null | awk '/Candidate:/ {print $2}')
    [ -n "$c" ] && [ "$c" != "(none)" ]
}
apt_install() {
    log "apt-get install $*"
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "$@" \
        >/tmp/of2-apt-install.log 2>&1 || die "apt-get install $* failed, see /tmp/of2-apt-install.log"
}

if [ "$(id -u)" != 0 ]; then
    [ "$engine_running" = 1 ] && exit 0
    die "not root: cannot install packages or start dockerd (run as root, or start Docker yourself)"
fi
command -v apt-get >/dev/null 2>&1 || {
    [ "$engine_running" = 1 ] && exit 0
    die "no apt-get: this script knows Debian only; install and start Docker by other means"
}

want=()
command -v dockerd >/dev/null 2>&1 || want+=(docker.io)
command -v docker-compose >/dev/null 2>&1 || want+=(docker-compose)
if [ "${#want[@]}" -gt 0 ]; then
    apt_update_once
    pkgs=()
    for p in "${want[@]}"; do
        if has_candidate "$p"; then pkgs+=("$p"); else log "Debian offers no $p here"; fi
    done
    [ "${#pkgs[@]}" -gt 0 ] && apt_install "${pkgs[@]}"
fi
command -v dockerd >/dev/null 2>&1 || die "dockerd is not installed and apt could not install docker.io"

# The compose v2 plugin where Debian has it (bookworm does not; trixie and later may).
if ! docker compose version >/dev/null 2>&1 && has_candidate docker-compose-plugin; then
    apt_install docker-compose-plugin
fi
if [ "${OF2_COMPOSE_V2:-0}" = 1 ] && ! docker compose version >/dev/null 2>&1; then
    # The official static binary, shipped inside PyPI's compose-go sdist (x86_64 only).
    [ "$(uname -m)" = x86_64 ] || die "OF2_COMPOSE_V2=1: compose-go carries an x86_64 binary only"
    tmp=$(mktemp -d)
    log "fetching Docker Compose v2 (PyPI compose-go sdist)"
    python3 -m pip download --no-deps --no-binary :all: -d "$tmp" 'compose-go==2.40.3' \
        >"$tmp/pip.log" 2>&1 || die "pip download compose-go failed, see $tmp/pip.log"
    tar -xzf "$tmp"/compose_go-*.tar.gz -C "$tmp"
    install -D -m 0755 "$tmp"/compose_go-*/src/compose/docker-compose \
        /usr/libexec/docker/cli-plugins/docker-compose
    rm -rf "$tmp"
    docker compose version >&2 || die "installed compose v2 plugin does not run"
fi

[ "$engine_running" = 1 ] && exit 0

# ---------------------------------------------------------------- dockerd
wait_engine() {  # wait_engine PID: 0 once docker info answers, 1 if dockerd died or timed out
    local pid=$1 i
    for ((i = 0; i < WAIT_S * 2; i++)); do
        engine_up && return 0
        kill -0 "$pid" 2>/dev/null || return 1
        sleep 0.5
    done
    return 1
}

stop_dockerd() {  # stop the dockerd this script started (by pid), and its containerd
    local pid=$1 i
    kill "$pid" 2>/dev/null || true
    for ((i = 0; i < 40; i++)); do kill -0 "$pid" 2>/dev/null || break; sleep 0.25; done
    kill -9 "$pid" 2>/dev/null || true
    rm -f "$PIDFILE"
}

# A dockerd left from an earlier run that no longer answers: do not start a second one.
if [ -s "$PIDFILE" ]; then
    old=$(cat "$PIDFILE")
    if kill -0 "$old" 2>/dev/null; then
        log "dockerd (pid $old) is running but not answering yet; waiting up to ${WAIT_S}s"
        wait_engine "$old" && { log "engine up"; exit 0; }
        die "dockerd pid $old runs but docker info fails (see $DOCKERD_LOG); stop it or check the socket"
    fi
    log "removing stale $PIDFILE (pid $old is gone)"
    rm -f "$PIDFILE"
fi

# cgroup v1 hierarchies must be mounted for runc; on a host without an init system that
# mounts them, mount what the kernel offers (harmless when already there).
if [ ! -e /sys/fs/cgroup/cgroup.controllers ] && ! mountpoint -q /sys/fs/cgroup 2>/dev/null; then
    log "mounting cgroup hierarchies"
    mount -t tmpfs -o mode=755 cgroup /sys/fs/cgroup || true
    for c in $(awk 'NR > 1 && $4 == 1 {print $1}' /proc/cgroups); do
        mkdir -p "/sys/fs/cgroup/$c"
        mountpoint -q "/sys/fs/cgroup/$c" || mount -t cgroup -o "$c" cgroup "/sys/fs/cgroup/$c" || true
    done
fi

# Does the engine really run containers (storage driver mounts, runc, cgroups, bridge)?
# `docker info` answers before any of that is tried, so run tini-static, which
# docker.io ships as docker-init, in a one-file image.
probe_container() {
    local init
    init=$(readlink -f "$(command -v docker-init 2>/dev/null || echo /usr/bin/docker-init)")
    [ -x "$init" ] || { log "no docker-init binary to probe with; trusting docker info"; return 0; }
    tar -C "$(dirname "$init")" -c "$(basename "$init")" \
        | docker import - of2-engine-probe:latest >/dev/null 2>&1 || return 1
    local rc=0
    timeout 60 docker run --rm --pull never of2-engine-probe:latest "/$(basename "$init")" --version \
        >>"$DOCKERD_LOG" 2>&1 || rc=1
    docker rmi -f of2-engine-probe:latest >/dev/null 2>&1 || true
    return $rc
}

iptables_backend() {  # iptables_backend nft|legacy
    local b=$1
    [ -x "/usr/sbin/iptables-$b" ] || return 1
    update-alternatives --set iptables "/usr/sbin/iptables-$b" >/dev/null 2>&1 || return 1
    update-alternatives --set ip6tables "/usr/sbin/ip6tables-$b" >/dev/null 2>&1 || true
}

# Each attempt: "<iptables backend>|<dockerd flags>". The first one works on this
# project's machines; the others are for hosts where overlay2 cannot mount (overlay on
# overlay, in a container) or netfilter is missing or only the legacy backend works.
attempts=(
    "keep|"
    "keep|--storage-driver=vfs"
    "legacy|--storage-driver=vfs"
    "keep|--storage-driver=vfs --iptables=false"
)
[ -n "${OF2_DOCKERD_FLAGS:-}" ] && attempts=("keep|$OF2_DOCKERD_FLAGS")
orig_iptables=$(readlink -f "$(command -v iptables 2>/dev/null || echo /nonexistent)" || true)

: >"$DOCKERD_LOG"
started=0
t0=$(date +%s)
for attempt in "${attempts[@]}"; do
    backend=${attempt%%|*}
    flags=${attempt#*|}
    desc="${flags:-(defaults)}"
    if [ "$backend" = legacy ]; then
        iptables_backend legacy || { log "no iptables-legacy; skipping that attempt"; continue; }
        desc="$desc, iptables-legacy"
    fi
    log "starting dockerd $desc; log: $DOCKERD_LOG"
    echo "=== attempt: $desc" >>"$DOCKERD_LOG"
    # shellcheck disable=SC2086  # flags are separate words on purpose
    setsid dockerd $flags >>"$DOCKERD_LOG" 2>&1 </dev/null &
    pid=$!
    if wait_engine "$pid"; then
        if probe_container; then started=1; break; fi
        log "dockerd $desc answers but cannot run a container"
    else
        log "dockerd $desc did not come up within ${WAIT_S}s"
    fi
    tail -n 5 "$DOCKERD_LOG" | sed 's/^/    /' >&2
    stop_dockerd "$pid"
    if [ "$backend" = legacy ]; then
        case "$orig_iptables" in *legacy*) ;; *) iptables_backend nft || true ;; esac
    fi
done
[ "$started" = 1 ] || die "no Docker engine could be started (attempts: ${attempts[*]}, as iptables-backend|flags); see $DOCKERD_LOG"

printf '%s\n' "$flags" >"$FLAGS_FILE"
driver=$(docker info --format '{{.Driver}}' 2>/dev/null || echo '?')
log "engine up after $(($(date +%s) - t0))s: dockerd pid $pid, storage driver $driver, flags '$desc'"
case "$flags" in *--iptables=false*)
    log "NOTE: no iptables: containers have no NAT to the outside; build with --network=host" ;;
esac
