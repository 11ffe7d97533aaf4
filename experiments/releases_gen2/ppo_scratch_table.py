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

Amendment 18 (B50' = 1 382 000, 50 x E_fixed in whole 2 000-step batches)::

    .venv/bin/python experiments/releases_gen2/ppo_scratch_table.py runs/gen2/scratch50_PushCube-v1 \
        --budgets 160000 256000 400000 640000 1024000 1382000 --b50 1382000 \
        --record experiments/releases_gen2/PushCube-v1/ppo_scratch --out <record folder>

``--record`` adds its host check: every point both runs hold, compared unit for unit with
amendment 8's committed points (equal: the new run extends that record).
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


def table(
    records: dict[int, dict],
    *,
    reference_160k: list[int] | None = None,
    budgets: tuple[int, ...] = BUDGETS,
    b50: int = B50,
    record_points: dict[int, dict] | None = None,
) -> dict:
    """Amendment 8's table (or amendment 18's, with its ``budgets`` and ``b50``) from each seed's
    ``compare.json`` record; ``record_points`` (seed: points) adds the unit-for-unit check against
    an earlier run's committed points."""
    missing = [f"seed {s} @ {b}" for s in SEEDS for b in budgets
               if f"ppo_scratch@{b}" not in records.get(s, {}).get("points", {})]  # fmt: skip
    if missing:
        raise ValueError(
            f"amendments 8 and 18 give no ratio before every point exists; missing {missing}"
        )
    rows = []
    for b in budgets:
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
    met = reached is None or reached >= b50
    ratio = {name: (None if reached is None else e / reached)
             for name, e in (("iterative", E_OPD), ("default", E_FIXED))}  # fmt: skip
    bound = {name: e / b50 for name, e in (("iterative", E_OPD), ("default", E_FIXED))}
    extra = {}
    if b50 != B50:
        extra["b50"] = b50
    if record_points is not None:
        extra["record_check"] = _record_check(records, record_points)
    return {
        "level": LEVEL,
        "rows": rows,
        "e_ppo": reached,
        "ratio": ratio,
        "ratio_below": bound if reached is None else None,
        "target_met": met,
        "host_check": host,
        **extra,
    }


def _record_check(records: dict[int, dict], record_points: dict[int, dict]) -> dict:
    """Per seed, the points both runs hold and whether their unit outcomes are equal."""
    seeds, same = {}, True
    for s in SEEDS:
        ref, new = record_points.get(s, {}), records[s]["points"]
        shared = sorted((k for k in ref if k in new), key=lambda k: int(k.split("@")[1]))
        equal = [k for k in shared if ref[k]["units"] == new[k]["units"]]
        seeds[str(s)] = {"shared": shared, "equal": equal}
        same = same and bool(shared) and equal == shared
    return {"seeds": seeds, "extends_record": same}


def _record_points(folder: Path, seed: int) -> dict:
    """A committed record's points of one seed (``points_seed<s>.json``, as ``--out`` writes them)."""
    return json.loads((folder / f"points_seed{seed}.json").read_text())


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", type=Path,
                   help="the folder of seed<s>/compare.json (or a record's points_seed<s>.json)")  # fmt: skip
    p.add_argument("--out", type=Path, default=None, help="the record folder")
    p.add_argument(
        "--budgets", type=int, nargs="+", default=list(BUDGETS), help="every budget read"
    )
    p.add_argument("--b50", type=int, default=B50, help="50 x OPD's env steps, in whole batches")
    p.add_argument("--record", type=Path, default=None,
                   help="an earlier run's record folder (points_seed<s>.json) to check unit for unit")  # fmt: skip
    args = p.parse_args(argv)
    records = {}
    for s in SEEDS:
        path = args.runs / f"seed{s}" / "compare.json"
        if path.is_file():
            records[s] = json.loads(path.read_text())
        elif (args.runs / f"points_seed{s}.json").is_file():  # a committed record's points
            records[s] = {"points": _record_points(args.runs, s)}
    ref_points = None
    if args.record is not None:
        ref_points = {s: _record_points(args.record, s) for s in SEEDS}
    out = table(records, reference_160k=first_generation_160k(), budgets=tuple(args.budgets),
                b50=args.b50, record_points=ref_points)  # fmt: skip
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
