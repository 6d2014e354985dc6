#!/usr/bin/env bash
# Builds the Lichtblick web target that scripts/viewer-check.sh opens, from a Lichtblick source
# tree, with its dependencies from the npm registry only. See docs/recordings.md ("Checking in
# a real viewer").
#
#   scripts/build-lichtblick.sh SRC [OUT]
#
# SRC  a Lichtblick source tree, tag v1.28.1 (the pins below are for it); this script fetches
#      no source. Elsewhere: git clone --branch v1.28.1 https://github.com/lichtblick-suite/lichtblick
# OUT  where to copy the build (a folder with index.html); default: SRC/web/.webpack, the
#      folder the build writes
#
# It changes SRC: the pins go into SRC/package.json ("resolutions"), SRC/yarn.lock is
# re-resolved for them, and a patch file is written to SRC/patches/. Running it again on the
# same tree is fine. Needs node >= 20 (Lichtblick's "engines") with its corepack, and network
# access to the npm registry; no GitHub, no other registry.
#
# BUILD_MEMORY_MB  the heap limit of the webpack process (default 8192)
set -euo pipefail

die() { echo "build-lichtblick: $*" >&2; exit 2; }
say() { echo "build-lichtblick: $*"; }

[[ $# -ge 1 ]] || die "usage: $0 SRC [OUT]"
src=$(cd "$1" && pwd) || die "$1: no such folder"
out=${2:-}
[[ -f "$src/package.json" && -f "$src/web/webpack.config.ts" ]] \
  || die "$src is not a Lichtblick source tree (no package.json and web/webpack.config.ts)"

node_major=$(node -p 'process.versions.node.split(".")[0]')
(( node_major >= 20 )) || die "node $(node --version) is too old: Lichtblick wants >= 20"
command -v corepack >/dev/null || die "no corepack (it ships with node >= 20)"
command -v npm >/dev/null || die "no npm (it ships with node)"

# The npm registry npm itself is set up to use here (a mirror, if one is configured).
REGISTRY=$(npm config get registry)
REGISTRY=${REGISTRY%/}
LICHTBLICK_VERSION=1.28.1
version=$(node -p 'require(process.argv[1]).version' "$src/package.json")
[[ "$version" == "$LICHTBLICK_VERSION" ]] \
  || say "warning: $src is Lichtblick $version; the pins here were made for $LICHTBLICK_VERSION"

# Yarn: the tree's .yarnrc.yml runs yarn through .yarn/yarn-wrapper.js, which refuses to run
# unless corepack started it (it needs COREPACK_ROOT), so a yarn from `npm i -g yarn` does not
# do. Corepack fetches the version package.json names ("packageManager": yarn@4.17.0); by
# default from yarn's own download site, which this machine cannot reach (the fetch fails):
# COREPACK_NPM_REGISTRY makes it take the same version from the npm registry. The shims go
# to a private folder, so nothing global changes.
shims=${XDG_CACHE_HOME:-$HOME/.cache}/of2/corepack-bin
mkdir -p "$shims"
corepack enable --install-directory "$shims" yarn
export PATH="$shims:$PATH"
export COREPACK_NPM_REGISTRY=$REGISTRY
export COREPACK_ENABLE_DOWNLOAD_PROMPT=0
# Yarn's default registry is its own alias of the npm registry; use the one npm uses.
export YARN_NPM_REGISTRY_SERVER=$REGISTRY
# The pins change yarn.lock, which a CI-style (immutable) install would refuse.
export YARN_ENABLE_IMMUTABLE_INSTALLS=0
# v1.28.1's electron (43.2.0) downloads nothing at install, but older ones (older tags) fetch
# their binary from GitHub in a postinstall script, which fails here; the web build never runs
# Electron.
export ELECTRON_SKIP_BINARY_DOWNLOAD=1
cd "$src"
say "yarn $(yarn --version), node $(node --version)"

# The pins: v1.28.1's yarn.lock names versions that the npm registry reached from here does not
# hold (404); each is pinned to the newest version it does hold. The code uses only what those
# versions have too (checked for each below).
#  - @lichtblick/rosbag2-web 1.0.5, @lichtblick/rosbag2 1.0.7 -> 1.0.0: the ROS 2 .db3 reader;
#    the suite imports Rosbag2, SqliteSqljs and ROS2_TO_DEFINITIONS, which 1.0.0 exports.
#  - flatbuffers_reflection 1.3.0 -> 0.0.7: mcap-support's flatbuffer schemas; it imports
#    BaseType, Schema, SchemaT, FieldT, Parser and Table, which 0.0.7 exports.
#  - @lichtblick/tsconfig 1.1.2 -> 1.0.0: the base compiler options every tsconfig extends;
#    1.0.0 is patched below.
#  - @lichtblick/eslint-plugin 2.0.7 -> 1.0.4: lint only, not used by the build, but yarn
#    installs every workspace's dependencies.
node - "$src/package.json" <<'EOF'
const fs = require("fs");
const file = process.argv[2];
const pkg = JSON.parse(fs.readFileSync(file, "utf8"));
Object.assign(pkg.resolutions, {
  "@lichtblick/rosbag2-web": "1.0.0",
  "@lichtblick/rosbag2": "1.0.0",
  "flatbuffers_reflection": "0.0.7",
  "@lichtblick/eslint-plugin": "1.0.4",
  "@lichtblick/tsconfig": "patch:@lichtblick/tsconfig@npm%3A1.0.0#./patches/of2-tsconfig-typescript6.patch",
});
fs.writeFileSync(file, JSON.stringify(pkg, null, 2) + "\n");
EOF
# @lichtblick/tsconfig 1.0.0 sets "moduleResolution": "node", which TypeScript 6 (v1.28.1 uses
# 6.0.3) rejects as deprecated (error TS5107) unless told "ignoreDeprecations": "6.0": both
# loading web/webpack.config.ts (ts-node) and the build's type check fail on it. The option
# only silences the deprecation; module resolution stays what 1.0.0 says.
mkdir -p patches
cat > patches/of2-tsconfig-typescript6.patch <<'EOF'
diff --git a/base.json b/base.json
--- a/base.json
+++ b/base.json
@@ -8,6 +8,7 @@
     "target": "es2022",
     "lib": ["es2022"],
     "moduleResolution": "node",
+    "ignoreDeprecations": "6.0",
     "esModuleInterop": true,
     "importHelpers": true,
 
EOF

say "installing dependencies from $REGISTRY"
t0=$(date +%s)
yarn install
t1=$(date +%s)
say "installed in $((t1 - t0)) s"

# The build, as the tree's web:build:prod script runs it, but started with node directly:
# through yarn, .yarn/yarn-wrapper.js would set NODE_OPTIONS to a 6 GB heap whatever was asked.
say "building the web target (webpack, production)"
NODE_OPTIONS="--max-old-space-size=${BUILD_MEMORY_MB:-8192}" \
  node node_modules/webpack-cli/bin/cli.js --mode production --config web/webpack.config.ts
t2=$(date +%s)
[[ -f web/.webpack/index.html ]] || die "the build left no web/.webpack/index.html"
say "built in $((t2 - t1)) s"

if [[ -n "$out" ]]; then
  mkdir -p "$out"
  cp -a web/.webpack/. "$out/"
  say "copied to $out"
fi
say "done: LICHTBLICK_WEB=${out:-$src/web/.webpack} scripts/viewer-check.sh"
