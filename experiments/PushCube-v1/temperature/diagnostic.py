"""Part A of PROTOCOL.md: the released teacher and student at several noise scales.

Usage (repository root):
    .venv/bin/python experiments/PushCube-v1/temperature/diagnostic.py \
        --out runs/temperature/diagnostic [--workers 2]

Scenes 900100-900179 x banks 0, 1 of the screening split (160 units); the reference of
every McNemar test is the teacher at its trained scale (``teacher_s1``). Amendment 1:
``--split heldout --teacher-only`` runs the teacher at scales 1 and 0 on the held-out
units 1000000-1000079 x banks 0, 1 (descriptive).
"""

import argparse
from pathlib import Path

import torch

from torchrl_wamopd.evaluation import PairedResult, paired_evaluate, write_report
from torchrl_wamopd.modules import WAMPolicy
from torchrl_wamopd.releases import Release
from torchrl_wamopd.utils import HELD_OUT_SEEDS, SCREENING_SEEDS
from torchrl_wamopd.workflows import wam_spec

TASK = "PushCube-v1"
FIRST, SCENES = 100, 80  # offsets into SCREENING_SEEDS: 900100-900179
POLICIES = {"teacher": (1.0, 0.5, 0.0), "student": (1.0, 0.0)}


def main(argv=None) -> PairedResult:
    p = argparse.ArgumentParser()
    p.add_argument("--out", required=True)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--split", choices=("screening", "heldout"), default="screening")
    p.add_argument("--teacher-only", action="store_true", help="the teacher at 1 and 0")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    rel = Release.load(TASK)
    models = {"teacher": rel.teacher, "student": rel.student}
    which = {"teacher": (1.0, 0.0)} if a.teacher_only else POLICIES
    policies = {
        f"{who}_s{s:g}": WAMPolicy(models[who], noise_scale=s)
        for who, scales in which.items()
        for s in scales
    }
    first = SCREENING_SEEDS.start + FIRST if a.split == "screening" else HELD_OUT_SEEDS.start
    spec = wam_spec(TASK, rel.codec, rel.teacher.config, seeds=range(first, first + SCENES),
                    banks=(0, 1), max_macro_steps=rel.horizon, workers=a.workers)  # fmt: skip
    out = Path(a.out)
    with torch.no_grad():
        result = paired_evaluate(
            policies, spec, reference="teacher_s1", out_path=out / "paired.json"
        )
    write_report(result, out)
    return result


if __name__ == "__main__":
    main()
