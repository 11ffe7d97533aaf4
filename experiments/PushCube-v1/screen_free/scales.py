"""PROTOCOL.md: OPD students and the released student at deployment noise scales.

Usage (repository root):
    .venv/bin/python experiments/PushCube-v1/screen_free/scales.py --split screening \
        --students long_iter_s0=runs/temperature/long_iter_s0 ... --scales 0.4 \
        --released-scales 0.8 0.6 0.4 --out runs/screen_free/screening
    .venv/bin/python experiments/PushCube-v1/screen_free/scales.py --split heldout \
        --students long_iter_s3=runs/screen_free/long_iter_s3 ... --scales S 1 \
        --released-scales S --out runs/screen_free/heldout --cache runs/outcome_cache

A student named N at scale s is the policy ``N@s`` (``WAMPolicy(noise_scale=s)`` over the
run's ``selected/adapters.safetensors``); the released student at s is ``released@s``.
Screening: scenes 900100-900179 x banks 0, 1, no teacher. Held-out: scenes
1000000-1000079 x banks 0, 1 beside the teacher and the released student at scale 1.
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
    p.add_argument("--task", default=TASK)
    p.add_argument("--students", nargs="*", default=[], metavar="NAME=RUN_DIR")
    p.add_argument("--scales", type=float, nargs="+", required=True)
    p.add_argument("--released-scales", type=float, nargs="*", default=[])
    p.add_argument("--out", required=True)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--cache", default=None)
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    rel = Release.load(a.task)
    models = {"teacher": rel.teacher, "released": rel.student} if a.split == "heldout" else {}
    for scale in a.released_scales:
        models[f"released@{scale:g}"] = WAMPolicy(rel.student, noise_scale=scale)
    for spec in a.students:
        name, _, run = spec.partition("=")
        path = Path(run) / "selected" / "adapters.safetensors"
        if not path.is_file():
            raise SystemExit(f"--students {spec}: no {path}")
        student = load_adapted(a.task, path)
        for scale in a.scales:
            models[f"{name}@{scale:g}"] = WAMPolicy(student, noise_scale=scale)
    split = SCREENING_SEEDS.start + 100 if a.split == "screening" else HELD_OUT_SEEDS.start
    spec = wam_spec(a.task, rel.codec, rel.student.config, seeds=range(split, split + 80), banks=(0, 1),
                    max_macro_steps=rel.horizon, workers=a.workers, cache_dir=a.cache)  # fmt: skip
    out = Path(a.out)
    run_file = out / ("paired.json" if spec.cache is None else "paired_run.json")
    with torch.no_grad():
        result = paired_evaluate(models, spec, reference="released" if a.split == "heldout" else next(iter(models)), out_path=run_file,
                                 cached=cached_policies(models, spec))  # fmt: skip
    write_report(result, out)
    return result


if __name__ == "__main__":
    main()
