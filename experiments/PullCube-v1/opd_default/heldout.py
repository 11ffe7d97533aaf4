"""Held-out evaluation of PROTOCOL.md: a recipe's three selected checkpoints on 160 units.

Usage:
    .venv/bin/python experiments/PullCube-v1/opd_default/heldout.py --task PullCube-v1 \
        --recipe scaled_iter --runs runs/opd_default --out runs/opd_default/heldout_PullCube \
        [--no-teacher] [--workers 2]

Seeds 1000000-1000079 x banks 0, 1 (``--split screening``: 900000 + ``--first-seed`` on,
for a rule that must not read held-out seeds); the released student is always evaluated
(its outcomes check the reuse of stored teacher outcomes, see analyse.py). ``--runs`` may
name several folders; each ``<recipe>_s<seed>`` is taken from the first that has it.
"""

import argparse
from pathlib import Path

import torch

from torchrl_wamopd.evaluation import PairedResult, paired_evaluate, write_report
from torchrl_wamopd.releases import Release
from torchrl_wamopd.utils import HELD_OUT_SEEDS, SCREENING_SEEDS
from torchrl_wamopd.workflows import cached_policies, load_adapted, save_plan_strips, wam_spec


def main(argv=None) -> PairedResult:
    p = argparse.ArgumentParser()
    p.add_argument("--task", required=True)
    p.add_argument("--recipe", required=True, nargs="*")
    p.add_argument(
        "--runs", required=True, nargs="+", help="folders with <recipe>_s<seed>/selected/"
    )
    p.add_argument("--out", required=True)
    p.add_argument("--seeds", type=int, default=80)
    p.add_argument("--first-seed", type=int, default=0, help="offset into the split's seeds")
    p.add_argument("--split", choices=("heldout", "screening"), default="heldout")
    p.add_argument("--train-seeds", type=int, nargs="*", default=[0, 1, 2])
    p.add_argument("--no-teacher", action="store_true")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--cache", default=None, help="OutcomeCache folder for teacher / released")
    p.add_argument(
        "--seed-cache-from",
        nargs="*",
        default=[],
        help="earlier paired.json files whose teacher / released outcomes seed it",
    )
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    rel = Release.load(a.task)
    models = {} if a.no_teacher else {"teacher": rel.teacher}
    models["released"] = rel.student
    for r in a.recipe:
        for s in a.train_seeds:
            name = f"{r}_s{s}"
            found = [Path(d) / name for d in a.runs if (Path(d) / name).is_dir()]
            if not found:
                raise SystemExit(f"no run folder {name} under any of --runs {a.runs}")
            models[name] = load_adapted(a.task, found[0] / "selected" / "adapters.safetensors")
    split = SCREENING_SEEDS if a.split == "screening" else HELD_OUT_SEEDS
    first = split.start + a.first_seed
    spec = wam_spec(a.task, rel.codec, rel.student.config, seeds=range(first, first + a.seeds),
                    banks=(0, 1), max_macro_steps=rel.horizon, workers=a.workers,
                    cache_dir=a.cache)  # fmt: skip
    for f in a.seed_cache_from if spec.cache is not None else ():
        res = PairedResult.from_json(f)
        cached = spec.cache.add_result(
            res, [q for q in ("teacher", "released") if q in res.policies]
        )
        print(f, "->", cached, "outcomes cached")
    out = Path(a.out)
    run_file = out / ("paired.json" if spec.cache is None else "paired_run.json")
    with torch.no_grad():
        result = paired_evaluate(models, spec, reference="released", out_path=run_file,
                                 cached=cached_policies(models, spec))  # fmt: skip
    write_report(result, out)
    plan = next((m for m in models if m not in ("teacher", "released")), "released")
    save_plan_strips(models[plan], plan, spec, codec=rel.codec, teacher=rel.teacher, out_dir=out)
    return result


if __name__ == "__main__":
    main()
