"""Independent hardening campaign (issue 44, second pass): bad inputs and faults.

Run from outside the test suite::

    OMP_NUM_THREADS=1 .venv/bin/python experiments/hardening_campaign2/campaign.py \
        --json experiments/hardening_campaign2/results.json

Every case is a small function in one of the ``cases_*.py`` tables; ``_harness.py``
classifies its outcome (clear / unclear / silent / data_loss / resumed; see README.md).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
import warnings
from collections import Counter
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))

import cases_buffers  # noqa: E402,F401 - registers its cases
import cases_cli  # noqa: E402,F401
import cases_config  # noqa: E402,F401
import cases_env  # noqa: E402,F401
import cases_eval  # noqa: E402,F401
import cases_faults  # noqa: E402,F401
import cases_files  # noqa: E402,F401
import cases_tensors  # noqa: E402,F401
import torch  # noqa: E402
from _harness import CASES, run_case  # noqa: E402
from tqdm import tqdm  # noqa: E402

GOOD = ("clear", "resumed")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path, help="write the per-case results here")
    parser.add_argument("-k", default=None, help="run only cases whose name contains this")
    parser.add_argument("--group", default=None, help="run only this group")
    args = parser.parse_args()
    torch.set_num_threads(1)
    warnings.filterwarnings("ignore")
    logging.disable(logging.WARNING)
    cases = [c for c in CASES if (args.k is None or args.k in c.name)
             and (args.group is None or c.group == args.group)]  # fmt: skip
    rows = []
    t0 = time.time()
    for c in tqdm(cases, desc="campaign", unit="case", file=sys.stderr):
        t = time.time()
        out = run_case(c)
        rows.append({"name": c.name, "group": c.group, "doc": c.doc, "outcome": out.outcome,
                     "detail": out.detail, "error_type": out.error_type,
                     "raised_in": out.raised_in, "seconds": round(time.time() - t, 2)})  # fmt: skip
    counts = Counter(r["outcome"] for r in rows)
    by_group: dict[str, Counter] = {}
    for r in rows:
        by_group.setdefault(r["group"], Counter())[r["outcome"]] += 1
    good = sum(counts[g] for g in GOOD)
    summary = {"cases": len(rows), "counts": dict(counts),
               "good_percent": round(100 * good / max(len(rows), 1), 1),
               "by_group": {g: dict(c) for g, c in sorted(by_group.items())},
               "seconds": round(time.time() - t0, 1), "torch": torch.__version__}  # fmt: skip
    for r in rows:
        if r["outcome"] not in GOOD:
            print(f"{r['outcome']:9s} {r['group']:8s} {r['name']}: {r['detail'][:160]}")
    print(json.dumps(summary, indent=1))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"summary": summary, "cases": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
