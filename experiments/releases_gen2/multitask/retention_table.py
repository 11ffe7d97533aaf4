"""RETENTION_PROTOCOL.md's table from the pair's retention `wamopd eval` folder (paired.json).

Per task of the pair: every policy's success, each OPD seed against the released student
(exact McNemar), the seeds' mean against it (sign-flip p over scenes, scene-cluster 95 %
bootstrap CI); then the protocol's two reads: the gain on the task OPD ran on, and the
-3 pp non-inferiority margin on every other task (the CI's lower end above it)::

    .venv/bin/python experiments/releases_gen2/multitask/retention_table.py runs/gen2/multi/retention
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from torchrl_wamopd.evaluation.result import PairedResult
from torchrl_wamopd.evaluation.statistics import seed_mean_difference

TRAINED_ON = "PushCube-v1"
MARGIN = -0.03


def task_table(result: PairedResult, task: str, names: list[str]) -> dict:
    """One task's rows: successes, per-seed comparisons, the seed mean against the released."""
    units = [u for u in result.units if u["task"] == task]
    outcome = {n: [bool(u["outcomes"][n]["success"]) for u in units] for n in result.policies}
    mean = seed_mean_difference(outcome["released"], [outcome[n] for n in names],
                                clusters=[u["seed"] for u in units], num_resamples=10_000,
                                seed=0)  # fmt: skip
    per_seed = {}
    for n in [*names, "teacher"]:
        c = result.compare(n, task=task)
        per_seed[n] = {k: c[k] for k in ("difference", "mcnemar_p", "ci_low", "ci_high",
                                         "discordant_better", "discordant_worse")}  # fmt: skip
    return {"units": len(units), "success": {n: sum(o) / len(o) for n, o in outcome.items()},
            "per_seed_vs_released": per_seed, "mean_vs_released": mean}  # fmt: skip


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("eval_dir", type=Path)
    p.add_argument("--prefix", default="opd_s", help="names of the OPD seeds' policies")
    args = p.parse_args(argv)
    result = PairedResult.from_json((args.eval_dir / "paired.json").read_text())
    names = [n for n in result.policies if n.startswith(args.prefix)]
    if len(names) < 2:
        raise ValueError(f"{args.eval_dir}: {len(names)} OPD seeds; the protocol reports no mean of fewer than two")
    if TRAINED_ON not in result.tasks:
        raise ValueError(f"{args.eval_dir} holds no {TRAINED_ON} units (tasks: {result.tasks})")
    tables = {t: task_table(result, t, names) for t in result.tasks}
    gain = tables[TRAINED_ON]["mean_vs_released"]
    out = {
        "trained_on": TRAINED_ON,
        "seeds": names,
        "margin": MARGIN,
        "tasks": tables,
        "gain_shown": bool(gain["difference"] > 0 and gain["sign_flip_p"] < 0.05),
        "retained": {t: bool(tab["mean_vs_released"]["ci_low"] > MARGIN)
                     for t, tab in tables.items() if t != TRAINED_ON},  # fmt: skip
    }
    (args.eval_dir / "retention_table.json").write_text(json.dumps(out, indent=2))
    for t, tab in tables.items():
        m = tab["mean_vs_released"]
        print(f"{t}: released {100 * tab['success']['released']:.1f} %, teacher "
              f"{100 * tab['success']['teacher']:.1f} %, OPD mean {100 * m['mean_other']:.1f} % "
              f"({100 * m['difference']:+.1f} pp, sign-flip p = {m['sign_flip_p']:.2g}, CI "
              f"[{100 * m['ci_low']:+.1f}, {100 * m['ci_high']:+.1f}])")  # fmt: skip
    print(f"gain on {TRAINED_ON}: {out['gain_shown']}; retained (CI above {100 * MARGIN:+.0f} pp): "
          f"{out['retained']}")  # fmt: skip
    return out


if __name__ == "__main__":
    main()
