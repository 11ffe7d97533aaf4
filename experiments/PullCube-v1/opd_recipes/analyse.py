"""Tables of the 160-unit evaluation in PROTOCOL.md: per training seed and mean over seeds.

Usage: python experiments/PullCube-v1/opd_recipes/analyse.py runs/opd/eval160/paired.json
"""

from __future__ import annotations

import json
import random
import sys
from pathlib import Path

from torchrl_wamopd.evaluation import PairedResult


def main(path: str) -> None:
    res = PairedResult.from_json(path)
    names = [p for p in res.policies if p.startswith("scaled_")]
    rows = []
    n = len(res.outcomes("released"))
    for p in ["teacher", *names]:
        c = res.compare(p, reference="released")
        rows.append(
            f"| {p} | {sum(res.outcomes(p))}/{n} | {100 * c['difference']:+.1f} pp | "
            f"{c['discordant_better']} won / {c['discordant_worse']} lost | {c['mcnemar_p']:.4g} | "
            f"[{100 * c['ci_low']:+.1f}, {100 * c['ci_high']:+.1f}] |"
        )
    # mean over training seeds: per unit, the seeds' mean success minus the released one
    units = res.to_dict()["units"]
    diffs = [
        (u["seed"], sum(u["outcomes"][p]["success"] for p in names) / len(names)
         - u["outcomes"]["released"]["success"])
        for u in units
    ]  # fmt: skip
    mean = sum(d for _, d in diffs) / len(diffs)
    seeds = sorted({s for s, _ in diffs})
    by_seed = {s: [d for t, d in diffs if t == s] for s in seeds}
    rng = random.Random(0)
    boots = []
    for _ in range(10_000):
        pick = [rng.choice(seeds) for _ in seeds]
        vals = [d for s in pick for d in by_seed[s]]
        boots.append(sum(vals) / len(vals))
    boots.sort()
    lo, hi = boots[249], boots[9749]
    # sign-flip randomisation test over scene-seed clusters (two-sided)
    obs = abs(sum(d for _, d in diffs))
    sums = [sum(by_seed[s]) for s in seeds]
    hits = sum(
        abs(sum(x if rng.random() < 0.5 else -x for x in sums)) >= obs - 1e-12
        for _ in range(10_000)
    )
    released = sum(res.outcomes("released"))
    print(f"units: {n}; released {released}/{n}")
    print("| policy | success | vs released | discordant | exact McNemar p | 95% CI |")
    print("|---|---|---|---|---|---|")
    print("\n".join(rows))
    print(
        f"| scaled, mean of {len(names)} seeds | "
        f"{100 * (released / n + mean):.1f}% | {100 * mean:+.1f} pp | | "
        f"{(hits + 1) / 10_001:.3g} (sign-flip over scenes) | [{100 * lo:+.1f}, {100 * hi:+.1f}] |"
    )
    out = Path(path).with_name("analysis.json")
    out.write_text(json.dumps({"rows": rows, "mean_diff": mean, "ci": [lo, hi]}, indent=2))


if __name__ == "__main__":
    main(sys.argv[1])
