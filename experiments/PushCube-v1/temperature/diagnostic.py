"""Part A of PROTOCOL.md: the released teacher and student at several noise scales.

Usage (repository root):
    .venv/bin/python experiments/PushCube-v1/temperature/diagnostic.py \
        --out runs/temperature/diagnostic [--workers 2]

Scenes 900100-900179 x banks 0, 1 of the screening split (160 units); the reference of
every McNemar test is the teacher at its trained scale (``teacher_s1``).
"""

import argparse

import torch

from torchrl_wamopd.modules import WAMPolicy
from torchrl_wamopd.releases import Release
from torchrl_wamopd.utils.checks import SCREENING_SEEDS
from torchrl_wamopd.workflows import evaluate_models

TASK = "PushCube-v1"
FIRST, SCENES = 100, 80  # offsets into SCREENING_SEEDS: 900100-900179
POLICIES = {"teacher": (1.0, 0.5, 0.0), "student": (1.0, 0.0)}


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--out", required=True)
    p.add_argument("--workers", type=int, default=2)
    a = p.parse_args()
    torch.set_num_threads(1)
    rel = Release.load(TASK)
    models = {"teacher": rel.teacher, "student": rel.student}
    policies = {
        f"{who}_s{s:g}": WAMPolicy(models[who], noise_scale=s)
        for who, scales in POLICIES.items()
        for s in scales
    }
    first = SCREENING_SEEDS.start + FIRST
    evaluate_models(
        TASK,
        policies,
        rel.codec,
        seeds=range(first, first + SCENES),
        banks=(0, 1),
        out_dir=a.out,
        max_macro_steps=rel.horizon,
        reference="teacher_s1",
        workers=a.workers,
    )


if __name__ == "__main__":
    main()
