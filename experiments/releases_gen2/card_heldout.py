"""Write a release's held-out checks into its card (RELEASE_RULE.md §4; chooses nothing).

Reads the `wamopd eval` folder of teacher and released student at their card temperatures
(160 units) and the held-out plan diagnostics written by `benchmarks/plan_diagnostics.py
--release DIR --json FILE`, then rewrites `card.json` and `card.md`::

    .venv/bin/python experiments/releases_gen2/card_heldout.py runs/gen2/PushCube-v1 \
        runs/gen2/heldout_PushCube-v1 runs/gen2/plan_PushCube-v1.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from torchrl_wamopd.evaluation.result import PairedResult
from torchrl_wamopd.trainers.release_card import card_markdown
from torchrl_wamopd.utils.io import atomic_write_json, atomic_write_text, read_json


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("release", type=Path)
    p.add_argument("eval_dir", type=Path)
    p.add_argument("plan_json", type=Path, nargs="?")
    args = p.parse_args(argv)
    card = read_json(args.release / "card.json")
    result = PairedResult.from_json((args.eval_dir / "paired.json").read_text())
    cmp = result.compare("teacher")  # against the reference, the released student
    seeds = sorted({u["seed"] for u in result.units})
    dep = card.get("deployment", {})
    held = {
        "units": len(result.units),
        "seeds": [seeds[0], seeds[-1]],
        "banks": sorted({u["bank"] for u in result.units}),
        "success": {
            "teacher": result.success_rate("teacher"),
            "student": result.success_rate("released"),
        },  # fmt: skip
        "successes": {
            "teacher": sum(bool(x) for x in result.outcomes("teacher")),
            "student": sum(bool(x) for x in result.outcomes("released")),
        },  # fmt: skip
        "noise_scales": {
            r: float(dep.get(f"{r}_noise_scale", 1.0)) for r in ("teacher", "student")
        },
        **{
            k: cmp[k]
            for k in (
                "difference",
                "mcnemar_p",
                "ci_low",
                "ci_high",
                "discordant_better",
                "discordant_worse",
            )
        },  # fmt: skip
    }
    if args.plan_json is not None:
        [diag] = json.loads(args.plan_json.read_text())
        held["plan_diagnostics"] = {"seeds": "held-out", **{k: v for k, v in diag.items()
                                                            if k in ("teacher", "student")}}  # fmt: skip
    card["heldout"] = held
    atomic_write_json(args.release / "card.json", card)
    atomic_write_text(args.release / "card.md", card_markdown(card))
    print(json.dumps({k: v for k, v in held.items() if k != "plan_diagnostics"}, indent=1))
    return held


if __name__ == "__main__":
    main()
