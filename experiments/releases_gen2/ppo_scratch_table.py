"""OPD_PROTOCOL.md amendment 8: env steps to the teacher's level, PPO from scratch against OPD.

Reads the seed folders ``ppo_scratch.sh`` writes (one ``compare.json`` each)::

    .venv/bin/python experiments/releases_gen2/ppo_scratch_table.py \
        runs/gen2/scratch_PushCube-v1 --out experiments/releases_gen2/PushCube-v1/ppo_scratch

Per budget: each seed's held-out successes (160 units) and their mean; E_PPO, the first
budget at which the mean reaches the teacher's level (77.5 %); and the ratios E_OPD / E_PPO
for amendment 8's E_OPD (the iterative seeds, 20 461) and amendment 9's E_fixed (the default
package, 27 624). Met when the mean stays below the level at every budget up to B50 = 1 024 000
or first reaches it at E_PPO >= B50. The 160 000 point is the host check: each seed's successes
must equal the first-generation comparison's (``PushCube-v1/compare_default/summary.json``),
since the state policy never sees the WAM pair. Nothing is given unless all three seeds hold
every budget. Writes ``ppo_scratch_table.json`` (and each seed's points) into ``--out``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

SEEDS = (0, 1, 2)
BUDGETS = (160_000, 256_000, 400_000, 640_000, 1_024_000)
LEVEL = 0.775
E_OPD = 20_461
E_FIXED = 27_624
B50 = 1_024_000
FIRST_GEN = Path(__file__).resolve().parents[1] / "PushCube-v1" / "compare_default" / "summary.json"


def first_generation_160k(path: Path = FIRST_GEN) -> list[int]:
    """Each seed's successes at 160 000 env steps in the first-generation comparison."""
    rows = json.loads(path.read_text())["ppo"]
    row = next(r for r in rows if r["budget"] == 160_000)
    return [int(p["successes"]) for p in row["points"]]


def table(records: dict[int, dict], *, reference_160k: list[int] | None = None) -> dict:
    """Amendment 8's table from each seed's ``compare.json`` record."""
    missing = [f"seed {s} @ {b}" for s in SEEDS for b in BUDGETS
               if f"ppo_scratch@{b}" not in records.get(s, {}).get("points", {})]  # fmt: skip
    if missing:
        raise ValueError(f"amendment 8 gives no ratio before every point exists; missing {missing}")
    rows = []
    for b in BUDGETS:
        pts = [records[s]["points"][f"ppo_scratch@{b}"] for s in SEEDS]
        units = {int(p["n_units"]) for p in pts}
        if units != {160}:
            raise ValueError(f"budget {b}: points hold {sorted(units)} units, not 160")
        succ = [int(p["successes"]) for p in pts]
        rows.append({"budget": b, "successes": succ, "mean": sum(succ) / (160 * len(succ))})
    reached = next((r["budget"] for r in rows if r["mean"] >= LEVEL), None)
    host = None
    if reference_160k is not None:
        host = {"reference": list(reference_160k), "measured": rows[0]["successes"],
                "same_host": rows[0]["successes"] == list(reference_160k)}  # fmt: skip
    met = reached is None or reached >= B50
    ratio = {name: (None if reached is None else e / reached)
             for name, e in (("iterative", E_OPD), ("default", E_FIXED))}  # fmt: skip
    bound = {name: e / B50 for name, e in (("iterative", E_OPD), ("default", E_FIXED))}
    return {
        "level": LEVEL,
        "rows": rows,
        "e_ppo": reached,
        "ratio": ratio,
        "ratio_below": bound if reached is None else None,
        "target_met": met,
        "host_check": host,
    }


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", type=Path,
                   help="the folder of seed<s>/compare.json (or a record's points_seed<s>.json)")  # fmt: skip
    p.add_argument("--out", type=Path, default=None, help="the record folder")
    args = p.parse_args(argv)
    records = {}
    for s in SEEDS:
        path = args.runs / f"seed{s}" / "compare.json"
        if path.is_file():
            records[s] = json.loads(path.read_text())
        elif (args.runs / f"points_seed{s}.json").is_file():  # a committed record's points
            records[s] = {"points": json.loads((args.runs / f"points_seed{s}.json").read_text())}
    out = table(records, reference_160k=first_generation_160k())
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "ppo_scratch_table.json").write_text(json.dumps(out, indent=2))
        for s, rec in records.items():
            keep = ("budget", "env_steps", "successes", "n_units", "units")
            pts = {k: {f: v[f] for f in keep} for k, v in rec["points"].items()}
            (args.out / f"points_seed{s}.json").write_text(json.dumps(pts, indent=2))
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
