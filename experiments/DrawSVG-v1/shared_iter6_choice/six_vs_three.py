"""Descriptive: each shared_iter6 seed against its own 3-round shared_iter checkpoint.

Paired on the 160 held-out units of round 16's and round 18's reports, after checking
that their teacher and released outcomes agree unit by unit (the same host behaviour).

Usage: .venv/bin/python experiments/DrawSVG-v1/shared_iter6_choice/six_vs_three.py
"""

import json
from pathlib import Path

from torchrl_wamopd.evaluation.statistics import (
    discordant_counts,
    mcnemar_exact,
    paired_bootstrap_ci,
)

RESULTS = Path(__file__).parents[3] / "docs" / "results"


def outcomes(name: str) -> dict:
    units = json.loads((RESULTS / name / "paired.json").read_text())["units"]
    return {(u["seed"], u["bank"]): u["outcomes"] for u in units}


def main() -> None:
    old, new = outcomes("drawsvg_shared_iter"), outcomes("drawsvg_shared_iter6")
    keys = sorted(old)
    if keys != sorted(new):
        raise SystemExit("the two reports do not cover the same units")
    for p in ("teacher", "released"):
        same = all(
            old[k][p]["success"] == new[k][p]["success"]
            and old[k][p]["first_obs_sha256"] == new[k][p]["first_obs_sha256"]
            for k in keys
        )
        print(f"{p} identical per unit: {same}")
    scenes = [k[0] for k in keys]
    for s in (0, 1, 2):
        three = [old[k][f"shared_iter_s{s}"]["success"] for k in keys]
        six = [new[k][f"shared_iter6_s{s}"]["success"] for k in keys]
        won, lost = discordant_counts(three, six)
        diff = (sum(six) - sum(three)) / len(keys)
        lo, hi = paired_bootstrap_ci(three, six, clusters=scenes, seed=0)
        print(
            f"seed {s}: 3 rounds {sum(three)}/{len(keys)}, 6 rounds {sum(six)}/{len(keys)}, "
            f"{100 * diff:+.1f} pp, won/lost {won}/{lost}, "
            f"exact McNemar p={mcnemar_exact(three, six):.3g}, "
            f"95 % CI [{100 * lo:+.1f}, {100 * hi:+.1f}] pp"
        )


if __name__ == "__main__":
    main()
