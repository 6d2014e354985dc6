#!/usr/bin/env bash
# Try the newest releases of every dependency: what would change if constraints.txt were lifted?
#
#   scripts/try-newest.sh [--keep DIR] [--report FILE] [--duration S]
#
# 1. A throwaway venv (DIR with --keep, else a temporary folder removed at the end) gets the
#    project with the newest releases pyproject.toml allows, ignoring constraints.txt.
# 2. The known-answer trials (the default OF² and PID tracking trials, 20 s, in-process and
#    bit-identical to the services' lockstep path) and the held-arm measurement run in the
#    pinned venv (.venv, or PINNED_PYTHON) and in the new one: scripts/known_answers.py.
# 3. A fast test subset (physics, the law, metrics, schemas, fidelity; no services) runs in
#    the new venv.
# 4. A report (Markdown, on stdout and in FILE with --report): the versions that moved, Eq. 33/34
#    old vs new to the last digit, the held arm, the tests that fail.
#
# Exit 0 when the newest releases change nothing the report checks, 1 when they change
# something (numbers or tests), 2 on bad usage. Not part of .ci/run: run it by hand or as a
# scheduled CI job. To adopt the new versions: scripts/update-constraints.sh DIR (needs --keep DIR),
# then follow docs/reproducibility.md ("Upgrading the pins").
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD

keep="" report="" duration=20
while [ $# -gt 0 ]; do
  case "$1" in
    --keep) keep=${2:?--keep needs a folder}; shift 2 ;;
    --report) report=${2:?--report needs a file}; shift 2 ;;
    --duration) duration=${2:?--duration needs seconds}; shift 2 ;;
    -h|--help) sed -n '2,21p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "try-newest.sh: unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done
pinned_py=${PINNED_PYTHON:-$ROOT/.venv/bin/python}
if [ ! -x "$pinned_py" ]; then
  echo "try-newest.sh: no pinned venv at $pinned_py; make it with the README's set-up command first" \
       "(or set PINNED_PYTHON)" >&2
  exit 2
fi

work=$(mktemp -d)
venv=${keep:-$work/venv}
cleanup() { rm -rf "$work"; }
trap cleanup EXIT

echo "== newest releases into $venv" >&2
[ -x "$venv/bin/python" ] || python3 -m venv "$venv"
"$venv/bin/pip" install -q --upgrade pip >&2
# PIP_CONSTRAINT= lifts any constraint file of the environment too; a copy of the tree is
# installed (not editable), so the tree's own egg-info and .venv stay as they are.
cp -r pyproject.toml README.md of2 of2tools services schemas "$work/"
PIP_CONSTRAINT="" "$venv/bin/pip" install -q --upgrade --upgrade-strategy eager "$work[test]" >&2
"$venv/bin/pip" freeze --exclude of2 > "$work/newest.txt"

echo "== known answers: pinned ($pinned_py) and newest" >&2
nice -n 10 "$pinned_py" scripts/known_answers.py --duration "$duration" > "$work/pinned.json"
nice -n 10 "$venv/bin/python" scripts/known_answers.py --duration "$duration" > "$work/newest.json"

echo "== fast test subset in the newest venv" >&2
# -p no:cacheprovider: the throwaway run leaves the tree's .pytest_cache alone
nice -n 10 "$venv/bin/python" -m pytest -q -p no:cacheprovider -m "not integration and not slow and not docker" \
  --junitxml="$work/tests.xml" \
  tests/test_sim_physics.py tests/test_sim_fidelity.py tests/test_actuator.py tests/test_of2_law.py \
  tests/test_metrics.py tests/test_known_answers.py tests/test_trajectories.py tests/test_schemas.py \
  tests/test_codec.py tests/test_lean_mcap.py tests/test_controllers.py tests/test_priors.py >&2 || true

args=(report --constraints constraints.txt --newest "$work/newest.txt" --pinned-json "$work/pinned.json"
      --newest-json "$work/newest.json" --junit "$work/tests.xml")
[ -n "$report" ] && args+=(--out "$report")
"$pinned_py" scripts/known_answers.py "${args[@]}"
