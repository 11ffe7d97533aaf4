"""Amendment 1's host check: does this host reproduce round 16's first three rounds?

Usage: .venv/bin/python experiments/DrawSVG-v1/shared_iter6_choice/host_check.py
           --runs runs/opd_drawsvg_shared_iter6 --recorded ../shared_iter_choice/selection
           --recorded-runs runs/opd_drawsvg_shared_iter_recorded

For each training seed, iterations 0-3 of the run's history
(``<run-name>_s{s}/selected/selection.json``, default ``shared_iter6``) are compared
field by field (wall times and the run's own wall clock excepted) with round 16's
recorded selection history. On a match, round 16's recorded incumbent selection is
laid out as a finished run under --recorded-runs
(``shared_iter_s{s}/selected/selection.json`` and ``.done``) for ``choose.py``; on a
mismatch nothing is laid out and the differing fields are printed.
"""

import argparse
import json
import math
from pathlib import Path

SKIP = {"wall_s"}


def same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return a == b


def main(argv=None) -> bool:
    p = argparse.ArgumentParser()
    p.add_argument("--runs", required=True)
    p.add_argument("--recorded", required=True)
    p.add_argument("--recorded-runs", required=True)
    p.add_argument("--run-name", default="shared_iter6", help="runs are <run-name>_s<seed>")
    a = p.parse_args(argv)
    lines = ["| seed | iterations compared | fields compared | differing (iteration: field) |",
             "|---|---|---|---|"]  # fmt: skip
    all_match = True
    for s in (0, 1, 2):
        rec = json.loads((Path(a.recorded) / f"shared_iter_s{s}.json").read_text())
        hist_f = Path(a.runs) / f"{a.run_name}_s{s}" / "selected" / "selection.json"
        if not hist_f.exists():
            lines.append(f"| {s} | - | - | no history at {hist_f} |")
            all_match = False
            continue
        hist = json.loads(hist_f.read_text())["history"]
        diffs, n = [], 0
        for old in rec["history"]:
            new = next((h for h in hist if h["iteration"] == old["iteration"]), None)
            if new is None:
                diffs.append(f"{old['iteration']}: missing")
                continue
            for k, v in old.items():
                if k in SKIP:
                    continue
                n += 1
                if not same(v, new.get(k)):
                    diffs.append(f"{old['iteration']}: {k} {v!r} vs {new.get(k)!r}")
        all_match &= not diffs
        lines.append(
            f"| {s} | {len(rec['history'])} | {n} | {'; '.join(diffs[:6]) or 'none'}"
            f"{' ...' if len(diffs) > 6 else ''} |"
        )
        if not diffs:
            out = Path(a.recorded_runs) / f"shared_iter_s{s}"
            (out / "selected").mkdir(parents=True, exist_ok=True)
            (out / "selected" / "selection.json").write_text(json.dumps(rec, indent=1))
            (out / ".done").touch()
    lines += ["", f"Host reproduces round 16: **{'yes' if all_match else 'no'}**."]
    print("\n".join(lines))
    return all_match


if __name__ == "__main__":
    main()
