#!/usr/bin/env bash
# Mutation testing of the core with mutmut (dev only, not in CI; docs/RESULTS.md has the last scores).
#
#   .venv/bin/pip install -r requirements/dev.txt     # once: mutmut 3.8.1
#   tools/mutation.sh                                  # every module of setup.cfg [mutmut]
#   tools/mutation.sh detection/nms fusion/tracking    # only these (paths under perception_nodes/, no .py)
#
# Configuration (modules mutated, the fast unit tests run): setup.cfg [mutmut]. Starts from a fresh
# mutants/ (mutmut's working copy, git-ignored), runs at low priority with one test child at a time,
# then prints the score per module (killed or timed out / all mutants) and every mutant not killed;
# `.venv/bin/mutmut show NAME` shows one. Exit status 1 when a module scores under 85 %.
set -euo pipefail
cd "$(dirname "$0")/.."
MUTMUT=.venv/bin/mutmut
[ -x "$MUTMUT" ] || { echo "mutmut is not installed: .venv/bin/pip install -r requirements/dev.txt" >&2; exit 2; }

patterns=()
modules=()
for m in "$@"; do
    m=${m%.py}; m=${m#perception_nodes/}; dotted="perception_nodes.${m//\//.}"
    patterns+=("${dotted}.*")
    modules+=("$dotted")
done

rm -rf mutants
mkdir mutants
# the report below is the verdict; mutmut's own exit status is not (its log: mutants/run.log)
nice -n 15 "$MUTMUT" run --max-children 1 "${patterns[@]}" > mutants/run.log 2>&1 || true
if ! find mutants -name '*.py.meta' | grep -q .; then
    tail -n 40 mutants/run.log >&2
    exit 2
fi
.venv/bin/python tools/mutation_report.py "${modules[@]}"
