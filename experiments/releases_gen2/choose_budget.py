"""The generation's student budget from every task's study.json (RELEASE_RULE.md §3).

Only tasks whose teacher passed the gate take part. Writes ``budget.json`` beside this
file and prints the table the rule read::

    .venv/bin/python experiments/releases_gen2/choose_budget.py runs/gen2/PushCube-v1 \
        runs/gen2/PullCube-v1
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from torchrl_wamopd.trainers.release_rule import STUDENT_BUDGETS, choose_student_budget
from torchrl_wamopd.utils.io import atomic_write_json, read_json

HERE = Path(__file__).resolve().parent


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("folders", type=Path, nargs="+")
    p.add_argument("--out", type=Path, default=HERE / "budget.json")
    args = p.parse_args(argv)
    studies = [read_json(f / "work" / "study.json") for f in args.folders]
    passed = {s["task"]: s["gaps_pp"] for s in studies if s["teacher_gate"]["passed"]}
    failed = [s["task"] for s in studies if not s["teacher_gate"]["passed"]]
    for s in studies:
        print(s["task"], "gate", "passed" if s["teacher_gate"]["passed"] else "FAILED",
              "temperatures", s["temperatures"], "gaps (pp)", s["gaps_pp"])  # fmt: skip
    out = {"budgets": list(STUDENT_BUDGETS), "tasks": sorted(passed), "gate_failed": failed,
           "gaps_pp": passed}  # fmt: skip
    if passed:
        gaps = {t: {int(b): g for b, g in by.items()} for t, by in passed.items()}
        out["student_budget"] = choose_student_budget(gaps)
    atomic_write_json(args.out, out)
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
