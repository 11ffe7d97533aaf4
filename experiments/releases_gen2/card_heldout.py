"""Write a release's held-out checks into its card (RELEASE_RULE.md §4; chooses nothing).

Reads the `wamopd eval` folder of teacher and released student at their card temperatures
(160 units) and the held-out plan diagnostics written by `benchmarks/plan_diagnostics.py
--release DIR --json FILE`, then rewrites `card.json` and `card.md` (a multi-task release: each
task's checks under `card["per_task"][task]["heldout"]`)::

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
    diags = json.loads(args.plan_json.read_text()) if args.plan_json is not None else None
    if not card.get("tasks"):
        if diags is not None and len(diags) != 1:
            raise ValueError(f"{args.plan_json} holds {len(diags)} tasks' diagnostics, not one")
        held = heldout_entry(card, result, None, diags[0] if diags else None)
        card["heldout"] = held
    else:
        by_task = {d["task"]: d for d in diags or []}
        missing = [t for t in card["tasks"] if diags is not None and t not in by_task]
        if missing:
            raise ValueError(f"{args.plan_json} holds no diagnostics of {missing}")
        for t in card["tasks"]:
            held = card["per_task"][t]["heldout"] = heldout_entry(card, result, t, by_task.get(t))
            print(
                t, json.dumps({k: v for k, v in held.items() if k != "plan_diagnostics"}, indent=1)
            )
    atomic_write_json(args.release / "card.json", card)
    atomic_write_text(args.release / "card.md", card_markdown(card))
    if not card.get("tasks"):
        print(json.dumps({k: v for k, v in held.items() if k != "plan_diagnostics"}, indent=1))
    return held


def heldout_entry(card: dict, result: PairedResult, task, diag) -> dict:
    """The held-out checks of one task (``task=None``: the result's only task)."""
    want = task or card["task"]
    if diag is not None and diag.get("task") not in (None, want):
        raise ValueError(f"plan diagnostics are of {diag.get('task')!r}, not {want!r}")
    units = [u for u in result.units if task is None or u["task"] == task]
    cmp = result.compare("teacher", task=task)  # against the reference, the released student
    seeds = sorted({u["seed"] for u in units})
    dep = card.get("deployment", {})
    held = {
        "units": len(units),
        "seeds": [seeds[0], seeds[-1]],
        "banks": sorted({u["bank"] for u in units}),
        "success": {
            "teacher": result.success_rate("teacher", task=task),
            "student": result.success_rate("released", task=task),
        },  # fmt: skip
        "successes": {
            "teacher": sum(bool(x) for x in result.outcomes("teacher", task=task)),
            "student": sum(bool(x) for x in result.outcomes("released", task=task)),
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
    if diag is not None:
        held["plan_diagnostics"] = {"seeds": "held-out", **{k: v for k, v in diag.items()
                                                            if k in ("teacher", "student")}}  # fmt: skip
    return held


if __name__ == "__main__":
    main()
