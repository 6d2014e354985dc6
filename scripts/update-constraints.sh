#!/usr/bin/env bash
# Rewrite constraints.txt from a venv that holds the releases to adopt.
#
#   scripts/update-constraints.sh VENV    # pin exactly what VENV has (e.g. try-newest.sh --keep VENV)
#   scripts/update-constraints.sh         # first run scripts/try-newest.sh (its report is printed), then pin
#
# The file's comment header is kept; every installed distribution except of2 itself is
# pinned to its installed version (pip freeze), sorted by name. `pip check` must pass first.
# Afterwards: the README's set-up command in a fresh clone, the suite, and the re-measured
# figures, as docs/reproducibility.md ("Upgrading the pins") says, in the same commit.
set -euo pipefail
cd "$(dirname "$0")/.."

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
venv=${1:-}
if [ -z "$venv" ]; then
  venv=$work/venv
  scripts/try-newest.sh --keep "$venv" || true  # exit 1 only says that something changed: read the report
fi
if [ ! -x "$venv/bin/pip" ]; then
  echo "update-constraints.sh: $venv is not a venv (no bin/pip)" >&2
  exit 2
fi
"$venv/bin/pip" check >&2
{
  sed -n '/^#/!q;p' constraints.txt
  "$venv/bin/pip" freeze --exclude of2 --exclude-editable | grep -v '^#' | grep '=='  # pip freeze lists by name
} > "$work/constraints.txt"
if cmp -s "$work/constraints.txt" constraints.txt; then
  echo "constraints.txt already pins exactly what $venv holds"
  exit 0
fi
diff -u constraints.txt "$work/constraints.txt" | grep '^[-+][^-+#]' || true
cp "$work/constraints.txt" constraints.txt
echo "constraints.txt rewritten; now follow docs/reproducibility.md, \"Upgrading the pins\""
