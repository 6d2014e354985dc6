#!/usr/bin/env bash
# Mutation testing of one core module against its fast unit tests (docs/testing.md).
#
#   scripts/mutation.sh law|metrics|analysis|firmware|actuator|codec|fastcheck [max-children]
#   scripts/mutation.sh check "PYTEST ARGS" MUTANT...
#
# Writes mutants/ (git-ignored) and prints mutmut's results; the kill rate is
# killed / (total - skipped). Needs `pip install -c constraints.txt -e '.[test,mutation]'`.
#
# `check` re-checks survivors of a run (mutants/ must be there) one at a time, each applied
# (`mutmut apply`) to a fresh scratch copy of the tracked files as they are now, with the JIT
# ON (set NUMBA_DISABLE_JIT=1 to check with it off): for the mutants a run cannot see because
# it runs the numba kernels as plain Python, and for tests added after the run. Prints one
# line a mutant: killed (and the first failing test) or SURVIVED.
set -euo pipefail
cd "$(dirname "$0")/.."
py=${PYTHON:-.venv/bin/python}
if [ "${1:-}" = "check" ]; then
  [ $# -ge 3 ] || { echo "usage: $0 check \"PYTEST ARGS\" MUTANT..." >&2; exit 2; }
  [ -d mutants ] || { echo "no mutants/: run $0 <module> first" >&2; exit 2; }
  targs=$2; shift 2
  root=$(pwd); py=$(cd "$(dirname "$py")" && pwd)/$(basename "$py")
  for name in "$@"; do
    scratch=$(mktemp -d)
    git ls-files -z | xargs -0 cp --parents -t "$scratch"
    cp -r mutants "$scratch/"
    if ! (cd "$scratch" && "$(dirname "$py")/mutmut" apply "$name" > /dev/null 2>&1); then
      echo "$name: could not be applied"
    # shellcheck disable=SC2086  # the pytest arguments are meant to be split
    elif (cd "$scratch" && PYTHONPATH="$scratch" NUMBA_DISABLE_JIT="${NUMBA_DISABLE_JIT:-0}" \
          "$py" -m pytest -x -q -p no:cacheprovider -rf $targs > "$scratch/log.txt" 2>&1); then
      echo "$name: SURVIVED"
    else
      echo "$name: killed: $(grep -m1 -E '^(FAILED|ERROR)' "$scratch/log.txt" || tail -1 "$scratch/log.txt")"
    fi
    rm -rf "$scratch"
  done
  cd "$root"
  exit 0
fi
case "${1:-}" in
  # The law's closed-loop and Hypothesis tests take minutes a mutant: its fast known-answer
  # tests (the filter against the ODE, observer-freeness, gains) decide.
  law)       mod=services/controller/of2_equations.py; tests="tests/test_of2_equations.py"
             kexpr="not closed_loop and not any_in_range and not same_inputs and not second_order" ;;
  metrics)   mod=of2/metrics.py;     tests="tests/test_metrics.py tests/test_known_answers.py" ;;
  analysis)  mod=of2/analysis.py; tests="tests/test_known_answers.py tests/test_metrics.py" ;;
  firmware)  mod=services/sim/firmware.py; tests="tests/test_firmware.py tests/test_limiter.py tests/test_sim_physics.py tests/test_sim_fidelity.py tests/test_realism.py" ;;
  actuator)  mod=services/sim/actuator.py; tests="tests/test_actuator.py tests/test_sim_physics.py" ;;
  codec)     mod=of2/codec.py;       tests="tests/test_codec.py tests/test_schemas.py tests/test_fastcheck.py tests/test_fastcheck_reasons.py" ;;
  # (of2.codec caches the compiled checkers: tests/conftest.py clears that cache before each
  # test under mutmut, or only the first test would be credited with reaching fastcheck's code.)
  fastcheck) mod=of2/fastcheck.py;   tests="tests/test_fastcheck.py tests/test_fastcheck_reasons.py tests/test_schemas.py tests/test_codec.py" ;;
  *) echo "usage: $0 law|metrics|analysis|firmware|actuator|codec|fastcheck [max-children]" >&2; exit 2 ;;
esac
# mutmut replaces each function by a trampoline numba cannot compile: the numba kernels
# (of2/jit.py) then run as the plain Python they are written in.
export NUMBA_DISABLE_JIT=1
tmp=$(mktemp)
cp pyproject.toml "$tmp"
trap 'cp "$tmp" pyproject.toml; rm -f "$tmp"' EXIT
# Narrow [tool.mutmut] to this module and its tests for the run (restored on exit).
KEXPR="${kexpr:-}" "$py" - "$mod" $tests <<'PY'
import os, re, sys
from pathlib import Path
mod = sys.argv[1]
tests = [t for t in sys.argv[2:] if Path(t).exists()]  # an older checkout may lack some
text = open("pyproject.toml").read()
text = re.sub(r"only_mutate = \[[^\]]*\]", "only_mutate = [%s]" % ", ".join(f'"{mod}"' for _ in [0]), text)
text = re.sub(r"pytest_add_cli_args_test_selection = \[[^\]]*\]",
              "pytest_add_cli_args_test_selection = [%s]" % ", ".join(f'"{t}"' for t in tests), text)
if os.environ.get("KEXPR"):
    text = text.replace('pytest_add_cli_args = ["-p", "no:cacheprovider", "-q"]',
                        'pytest_add_cli_args = ["-p", "no:cacheprovider", "-q", "-k", "%s"]' % os.environ["KEXPR"])
open("pyproject.toml", "w").write(text)
PY
rm -rf mutants
"$(dirname "$py")/mutmut" run --max-children "${2:-1}" > /dev/null 2>&1 || true
"$(dirname "$py")/mutmut" results --all true > "mutants/results-$1.txt" 2>&1 || "$(dirname "$py")/mutmut" results > "mutants/results-$1.txt" 2>&1 || true
killed=$(grep -c ": killed" "mutants/results-$1.txt" || true)
total=$(grep -c ": " "mutants/results-$1.txt" || true)
skipped=$(grep -c ": skipped" "mutants/results-$1.txt" || true)
echo "$1: $killed killed of $((total - skipped)) ($(grep -v ': killed' "mutants/results-$1.txt" | grep -c ': ' || true) not killed; see mutants/results-$1.txt)"
