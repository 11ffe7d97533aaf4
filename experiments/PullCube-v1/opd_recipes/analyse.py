"""Tables of the 160-unit evaluation in PROTOCOL.md: per training seed and mean over seeds.

Usage: python experiments/PullCube-v1/opd_recipes/analyse.py runs/opd/eval160/paired.json
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from torchrl_wamopd.evaluation import PairedResult, seed_mean_difference


def main(path: str) -> dict:
    """Print the table and write ``analysis.json`` next to ``path``; return what it holds."""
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
    units = res.units
    m = seed_mean_difference(
        res.outcomes("released"), [res.outcomes(p) for p in names],
        clusters=[u["seed"] for u in units], seed=0,
    )  # fmt: skip
    mean, lo, hi = m["difference"], m["ci_low"], m["ci_high"]
    released = sum(res.outcomes("released"))
    print(f"units: {n}; released {released}/{n}")
    print("| policy | success | vs released | discordant | exact McNemar p | 95% CI |")
    print("|---|---|---|---|---|---|")
    print("\n".join(rows))
    print(
        f"| scaled, mean of {len(names)} seeds | "
        f"{100 * (released / n + mean):.1f}% | {100 * mean:+.1f} pp | | "
        f"{m['sign_flip_p']:.3g} (sign-flip over scenes) | [{100 * lo:+.1f}, {100 * hi:+.1f}] |"
    )
    out = Path(path).with_name("analysis.json")
    result = {"rows": rows, "mean_diff": mean, "ci": [lo, hi]}
    out.write_text(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main(sys.argv[1])
