"""Per-module mutation score from mutmut's result files (mutants/**/*.py.meta); used by tools/mutation.sh.

Killed = killed by a test or timed out (mutmut's own score); every other status (survived, no tests,
suspicious, segfault, not checked) counts against the module. Lists each mutant that was not killed;
with --diff, each one's change too (as `mutmut show NAME`, in one process).

    .venv/bin/python tools/mutation_report.py [--diff] [perception_nodes.detection.nms ...]
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

KILLED = {1, 3, 24, -24, 36, 152, 255}  # mutmut stats.status_by_exit_code: killed / timeout
NAMES = {0: "survived", 5: "no tests", 33: "no tests", 34: "skipped", 35: "suspicious", 37: "type check",
         -11: "segfault", -9: "segfault", None: "not checked"}


def main(argv: list[str]) -> int:
    diff = "--diff" in argv
    modules = [a for a in argv[1:] if a != "--diff"]  # dotted names; none: every module run
    failing = 0
    rows = []
    for meta in sorted(Path("mutants").rglob("*.py.meta")):
        module = str(meta.relative_to("mutants"))[: -len(".py.meta")].replace("/", ".")
        if modules and module not in modules:
            continue
        codes = json.loads(meta.read_text())["exit_code_by_key"]
        if not codes:
            continue
        left = {k: v for k, v in codes.items() if v not in KILLED}
        score = 100.0 * (len(codes) - len(left)) / len(codes)
        failing += score < 85.0
        rows.append((module, len(codes), len(codes) - len(left), score, left))
    print(f"{'module':45s} {'mutants':>8s} {'killed':>7s} {'score':>7s}")
    for module, total, killed, score, _ in rows:
        print(f"{module:45s} {total:8d} {killed:7d} {score:6.1f}%")
    total = sum(r[1] for r in rows)
    killed = sum(r[2] for r in rows)
    if total:
        print(f"{'all':45s} {total:8d} {killed:7d} {100.0 * killed / total:6.1f}%")
    for module, _, _, _, left in rows:
        for key, code in sorted(left.items(), key=lambda kv: _order(kv[0])):
            print(f"  {NAMES.get(code, f'exit {code}'):10s} {key}")
            if diff:
                print(_diff(key, module))
    return 1 if failing else 0


def _diff(key: str, module: str) -> str:
    from mutmut.mutation.diff_apply import get_diff_for_mutant

    lines = get_diff_for_mutant(key, path=module.replace(".", "/") + ".py").splitlines()
    return "\n".join("      " + line for line in lines if not line.startswith(("---", "+++")))


def _order(key: str) -> tuple[str, int]:
    name, _, number = key.rpartition("_")
    return name, int(number) if number.isdigit() else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
