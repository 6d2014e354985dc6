#!/usr/bin/env bash
# The real-viewer check: a fresh recording with the shipped layout in a Lichtblick web build,
# in headless Chromium; fails on any topic error, alert or console error and saves screenshots
# of the 3D and plot panels. See docs/recordings.md ("Checking in a real viewer").
#
#   LICHTBLICK_WEB=/path/to/lichtblick/web/.webpack scripts/viewer-check.sh [SHOTS_DIR] [RECORDING]
#
# LICHTBLICK_WEB  a Lichtblick web build (the folder with its index.html); required;
#                 scripts/build-lichtblick.sh makes one
# CHROMIUM        the browser (default: chromium on PATH, Debian's package)
# VIEWER_CHECK_NODE  where playwright-core is installed from the npm registry on first use
#                 (default ~/.cache/of2/viewer-check)
# SHOTS_DIR       where the screenshots go (default: a new temporary folder)
# RECORDING       an MCAP file to open instead of a fresh `of2 trial tracking --duration 5`
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
PLAYWRIGHT_CORE_VERSION=1.66.1

die() { echo "viewer-check: $*" >&2; exit 2; }
[[ -n "${LICHTBLICK_WEB:-}" ]] || die "set LICHTBLICK_WEB to a Lichtblick web build (the folder with its index.html)"
[[ -f "$LICHTBLICK_WEB/index.html" ]] || die "$LICHTBLICK_WEB has no index.html: not a Lichtblick web build"
chromium=${CHROMIUM:-$(command -v chromium || command -v chromium-browser || true)}
[[ -x "$chromium" ]] || die "no Chromium found: install Debian's chromium or set CHROMIUM"
command -v node >/dev/null || die "node is needed (Debian's nodejs)"

node_dir=${VIEWER_CHECK_NODE:-$HOME/.cache/of2/viewer-check}
if [[ ! -f "$node_dir/node_modules/playwright-core/package.json" ]]; then
  mkdir -p "$node_dir"
  echo "viewer-check: installing playwright-core $PLAYWRIGHT_CORE_VERSION into $node_dir"
  PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD=1 npm install --prefix "$node_dir" --no-audit --no-fund --silent \
    "playwright-core@$PLAYWRIGHT_CORE_VERSION"
fi

work=$(mktemp -d "${TMPDIR:-/tmp}/of2-viewer-check.XXXXXX")
trap 'rm -rf "$work"' EXIT
shots=${1:-$work/shots}
recording=${2:-}
if [[ -z "$recording" ]]; then
  of2=${OF2:-$repo/.venv/bin/of2}
  [[ -x "$of2" ]] || of2=$(command -v of2) || die "no of2 command (install the project, or set OF2)"
  echo "viewer-check: recording a 5 s tracking trial"
  "$of2" trial tracking --duration 5 --out "$work/run" --spawn always >"$work/trial.log" 2>&1 \
    || { cat "$work/trial.log" >&2; die "the trial failed"; }
  recording=$(find "$work/run" -name '*.mcap' -print -quit)
  [[ -n "$recording" ]] || { cat "$work/trial.log" >&2; die "the trial left no MCAP file in $work/run"; }
fi
[[ -f "$recording" ]] || die "$recording: no such file"

node "$repo/scripts/viewer-check.cjs" --web "$LICHTBLICK_WEB" --recording "$recording" \
  --layout "$repo/docs/foxglove-layout.json" --shots "$shots" --chromium "$chromium" \
  --playwright "$node_dir/node_modules/playwright-core"
