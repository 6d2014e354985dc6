#!/usr/bin/env bash
# Build the local base image of2-base:bookworm-python without any container registry:
# debootstrap a minimal Debian bookworm (python3 3.11, python3-venv, python3-pip,
# ca-certificates) from the Debian mirror this machine's apt uses, then `docker import`.
#
# Idempotent: does nothing when the image exists. The root file system is kept as a
# tarball ($OF2_BASE_CACHE, default /var/cache/of2/of2-base-bookworm-python.tar) so that
# a wiped Docker data directory costs only an import. Seen here: debootstrap ~45 s,
# import ~3 s, image ~190 MB.
#
# Environment:
#   OF2_BASE_IMAGE   image name (default of2-base:bookworm-python)
#   OF2_BASE_CACHE   cached root file system tarball ("" to not cache)
#   OF2_DEBIAN_MIRROR  Debian mirror URL (default: the one in /etc/apt/sources.list*)
#   OF2_BASE_REBUILD=1 rebuild even if the image or the tarball exists
#
# Needs root and a running engine (scripts/docker-engine.sh).
set -euo pipefail

log() { printf 'docker-base-image: %s\n' "$*" >&2; }
die() { printf 'docker-base-image: ERROR: %s\n' "$*" >&2; exit 1; }

IMAGE=${OF2_BASE_IMAGE:-of2-base:bookworm-python}
CACHE=${OF2_BASE_CACHE-/var/cache/of2/of2-base-bookworm-python.tar}
SUITE=bookworm
PACKAGES=python3,python3-venv,python3-pip,ca-certificates

command -v docker >/dev/null 2>&1 || die "no docker client; run scripts/docker-engine.sh first"
timeout 20 docker info >/dev/null 2>&1 || die "Docker engine not answering; run scripts/docker-engine.sh first"

if [ "${OF2_BASE_REBUILD:-0}" != 1 ] && docker image inspect "$IMAGE" >/dev/null 2>&1; then
    log "$IMAGE already exists"
    exit 0
fi
[ "$(id -u)" = 0 ] || die "debootstrap needs root"

# The mirror: the first plain Debian archive (not security, not a third-party repository)
# in the apt sources, deb822 (*.sources) or one-line (*.list) format.
find_mirror() {
    local f uri
    for f in /etc/apt/sources.list.d/*.sources; do
        [ -f "$f" ] || continue
        # stanza-wise: URIs of stanzas whose Suites include bookworm
        uri=$(awk -v suite="$SUITE" '
            BEGIN { RS = ""; FS = "\n" }
            {
                uris = ""; ok = 0
                for (i = 1; i <= NF; i++) {
                    if ($i ~ /^URIs:/) { sub(/^URIs:[ \t]*/, "", $i); uris = $i }
                    if ($i ~ /^Suites:/ && $i ~ ("[ \t]" suite "([ \t]|$)")) ok = 1
                }
                if (ok && uris != "") { split(uris, u, /[ \t]+/); print u[1] }
            }' "$f" | grep -v -i security | head -n 1 || true)
        [ -n "$uri" ] && { echo "$uri"; return 0; }
    done
    for f in /etc/apt/sources.list /etc/apt/sources.list.d/*.list; do
        [ -f "$f" ] || continue
        uri=$(awk -v suite="$SUITE" '$1 == "deb" {
                  n = 2; if ($2 ~ /^\[/) { while ($n !~ /\]$/) n++; n++ }
                  if ($(n + 1) == suite) print $n }' "$f" | grep -v -i security | head -n 1 || true)
        [ -n "$uri" ] && { echo "$uri"; return 0; }
    done
    echo http://deb.debian.org/debian
}

t0=$(date +%s)
if [ "${OF2_BASE_REBUILD:-0}" = 1 ] || [ -z "$CACHE" ] || [ ! -s "$CACHE" ]; then
    MIRROR=${OF2_DEBIAN_MIRROR:-$(find_mirror)}
    if ! command -v debootstrap >/dev/null 2>&1; then
        log "installing debootstrap"
        DEBIAN_FRONTEND=noninteractive apt-get update -qq >/tmp/of2-apt-update.log 2>&1 \
            || die "apt-get update failed, see /tmp/of2-apt-update.log"
        DEBIAN_FRONTEND=noninteractive apt-get install -y -q debootstrap >/tmp/of2-apt-install.log 2>&1 \
            || die "apt-get install debootstrap failed, see /tmp/of2-apt-install.log"
    fi
    work=$(mktemp -d /var/tmp/of2-base.XXXXXX)
    trap 'rm -rf "$work"' EXIT
    rootfs=$work/rootfs
    log "debootstrap $SUITE (minbase + $PACKAGES) from $MIRROR; log: $work/debootstrap.log"
    if ! debootstrap --variant=minbase --include="$PACKAGES" "$SUITE" "$rootfs" "$MIRROR" \
        >"$work/debootstrap.log" 2>&1; then
        tail -n 20 "$work/debootstrap.log" >&2
        cp "$work/debootstrap.log" /tmp/of2-debootstrap.log 2>/dev/null || true
        die "debootstrap failed (log copied to /tmp/of2-debootstrap.log)"
    fi
    log "debootstrap done after $(($(date +%s) - t0))s"
    # Slim it: no package cache, no apt lists, no docs or man pages; docker supplies
    # hostname, hosts and resolv.conf at run time.
    rm -rf "$rootfs"/var/cache/apt/archives/*.deb "$rootfs"/var/lib/apt/lists/* \
        "$rootfs"/usr/share/doc/* "$rootfs"/usr/share/man/* "$rootfs"/usr/share/info/* \
        "$rootfs"/var/log/*.log "$rootfs"/var/cache/debconf/*-old "$rootfs"/tmp/*
    : >"$rootfs/etc/hostname"
    : >"$rootfs/etc/resolv.conf"
    tarball=${CACHE:-$work/rootfs.tar}
    mkdir -p "$(dirname "$tarball")"
    tar -C "$rootfs" --numeric-owner --xattrs -cf "$tarball.partial" .
    mv "$tarball.partial" "$tarball"
else
    tarball=$CACHE
    log "using cached root file system $tarball"
fi

log "docker import $tarball as $IMAGE"
docker import \
    --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    --change 'ENV LANG=C.UTF-8' \
    --change 'CMD ["python3"]' \
    --change "LABEL org.opencontainers.image.title=$IMAGE org.opencontainers.image.description=Debian-$SUITE-minbase-with-python3" \
    --message "debootstrap $SUITE minbase + $PACKAGES" \
    "$tarball" "$IMAGE" >/dev/null

docker run --rm --pull never --network none "$IMAGE" \
    python3 -c 'import ssl, venv, ensurepip, sys; print("python", sys.version.split()[0])' >&2 \
    || die "$IMAGE was imported but python3 does not run in it"
log "built $IMAGE in $(($(date +%s) - t0))s"
