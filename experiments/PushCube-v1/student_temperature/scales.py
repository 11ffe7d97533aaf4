"""PROTOCOL.md: long_iter's selected students (seeds 0-2) at several deployment scales.

Usage (repository root):
    .venv/bin/python experiments/PushCube-v1/student_temperature/scales.py --split screening \
        --scales 1 0.8 0.6 --runs runs/temperature --out runs/student_temperature/screening
    .venv/bin/python experiments/PushCube-v1/student_temperature/scales.py --split heldout \
        --scales S --runs runs/temperature --out runs/student_temperature/heldout \
        --cache runs/outcome_cache

Screening: scenes 900100-900179 x banks 0, 1, reference long_iter_s0@1. Held-out: scenes
1000000-1000079 x banks 0, 1 beside the teacher and the released student (cached).
"""

import argparse
from pathlib import Path

import torch

from torchrl_wamopd.evaluation import PairedResult, paired_evaluate, write_report
from torchrl_wamopd.modules import WAMPolicy
from torchrl_wamopd.releases import Release
from torchrl_wamopd.utils import HELD_OUT_SEEDS, SCREENING_SEEDS
from torchrl_wamopd.workflows import cached_policies, load_adapted, wam_spec

TASK = "PushCube-v1"


def main(argv=None) -> PairedResult:
    p = argparse.ArgumentParser()
    p.add_argument("--split", choices=("screening", "heldout"), required=True)
    p.add_argument("--scales", type=float, nargs="+", required=True)
    p.add_argument("--runs", required=True, help="folder with long_iter_s<seed>/selected/")
    p.add_argument("--out", required=True)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--cache", default=None)
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    rel = Release.load(TASK)
    models = {}
    if a.split == "heldout":
        models = {"teacher": rel.teacher, "released": rel.student}
    for s in (0, 1, 2):
        student = load_adapted(
            TASK, Path(a.runs) / f"long_iter_s{s}" / "selected" / "adapters.safetensors"
        )
        for scale in a.scales:
            models[f"long_iter_s{s}@{scale:g}"] = WAMPolicy(student, noise_scale=scale)
    if a.split == "screening":
        first, reference = SCREENING_SEEDS.start + 100, "long_iter_s0@1"
    else:
        first, reference = HELD_OUT_SEEDS.start, "released"
    spec = wam_spec(TASK, rel.codec, rel.student.config, seeds=range(first, first + 80), banks=(0, 1),
                    max_macro_steps=rel.horizon, workers=a.workers, cache_dir=a.cache)  # fmt: skip
    out = Path(a.out)
    run_file = out / ("paired.json" if spec.cache is None else "paired_run.json")
    with torch.no_grad():
        result = paired_evaluate(models, spec, reference=reference, out_path=run_file,
                                 cached=cached_policies(models, spec))  # fmt: skip
    write_report(result, out)
    return result


if __name__ == "__main__":
    main()
