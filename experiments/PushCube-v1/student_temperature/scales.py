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

from torchrl_wamopd.modules import WAMPolicy
from torchrl_wamopd.releases import Release
from torchrl_wamopd.utils.checks import HELD_OUT_SEEDS, SCREENING_SEEDS
from torchrl_wamopd.workflows import evaluate_models, load_adapted

TASK = "PushCube-v1"


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--split", choices=("screening", "heldout"), required=True)
    p.add_argument("--scales", type=float, nargs="+", required=True)
    p.add_argument("--runs", required=True, help="folder with long_iter_s<seed>/selected/")
    p.add_argument("--out", required=True)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--cache", default=None)
    a = p.parse_args()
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
    evaluate_models(
        TASK,
        models,
        rel.codec,
        seeds=range(first, first + 80),
        banks=(0, 1),
        out_dir=a.out,
        max_macro_steps=rel.horizon,
        reference=reference,
        workers=a.workers,
        cache_dir=a.cache,
    )


if __name__ == "__main__":
    main()
