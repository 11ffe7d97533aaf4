"""The second-generation release rule on one task's release folder (RELEASE_RULE.md).

Reads a folder written by ``wamopd release`` (codec, teacher, card, demos under work/),
then:

1. the teacher gate from the card's screening numbers (S1);
2. one-step students at every candidate budget, distilled exactly as ``wamopd release``
   distils (same contexts, seed and optimiser), saved under ``candidates/``;
3. S2: the teacher and every candidate at every noise scale -> deployment temperatures;
4. S3: the teacher and every candidate, each at its S2 temperature -> the gaps the
   budget rule reads.

Writes ``<folder>/work/study.json``. Usage (one core)::

    OMP_NUM_THREADS=1 taskset -c 0 .venv/bin/python experiments/releases_gen2/study.py \
        runs/gen2/PushCube-v1
"""

from __future__ import annotations

import argparse
import functools
import time
from pathlib import Path

import torch

from torchrl_wamopd.evaluation import PairedSpec, paired_evaluate
from torchrl_wamopd.evaluation.runner import policy_fingerprint
from torchrl_wamopd.models import FrameAutoencoder
from torchrl_wamopd.modules import WAMPolicy, WorldActionModel
from torchrl_wamopd.trainers.release import distill_student
from torchrl_wamopd.trainers.release_config import ReleaseConfig
from torchrl_wamopd.trainers.release_data import demo_contexts, load_demo_data
from torchrl_wamopd.trainers.release_rule import (
    NOISE_SCALES,
    STUDENT_BUDGETS,
    deployment_temperatures,
    screen_temperatures,
    teacher_gate,
)
from torchrl_wamopd.transforms import make_wam_env
from torchrl_wamopd.utils.io import atomic_write_json, read_json

S2 = {"seeds": list(range(900_100, 900_120)), "banks": [0]}
S3 = {"seeds": list(range(900_200, 900_220)), "banks": [0]}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("folder", type=Path)
    p.add_argument("--budgets", type=int, nargs="+", default=list(STUDENT_BUDGETS))
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    folder = args.folder
    cfg = ReleaseConfig.from_dict(read_json(folder / "release_config.json"))
    card = read_json(folder / "card.json")
    t0 = time.time()
    s1 = card["screening"]
    gate = teacher_gate(s1["teacher_success"], card["plan_diagnostics"]["teacher"])
    codec = FrameAutoencoder.from_pretrained(folder / "codec")
    teacher = WorldActionModel.from_pretrained(folder / "teacher")
    demos, _ = load_demo_data(cfg, folder / "work" / "demos", progress=False)
    contexts = demo_contexts(cfg, demos, codec)
    models = {"teacher": teacher}
    for b in args.budgets:
        out = folder / "candidates" / f"student_{b}"
        if (out / "model.safetensors").exists():
            student = WorldActionModel.from_pretrained(out)
        else:
            student, _ = distill_student(teacher, contexts, steps=b,
                                         batch_size=cfg.student.student_batch_size, lr=cfg.student.student_lr,
                                         seed=cfg.seed, progress=False)  # fmt: skip
            student.save_pretrained(out)
        models[f"student_{b}"] = student
    env_fn = functools.partial(make_wam_env, cfg.task, codec=codec, config=teacher.config,
                               max_macro_steps=cfg.screening.max_macro_steps)  # fmt: skip
    counts = screen_temperatures(models, env_fn, task=cfg.task, scales=NOISE_SCALES,
                                 max_macro_steps=cfg.screening.max_macro_steps,
                                 out_path=folder / "work" / "study_s2.json",
                                 cache_dir=folder / "work" / "outcome_cache",
                                 env_key=policy_fingerprint(codec), **S2)  # fmt: skip
    temps = deployment_temperatures(counts)
    policies = {n: WAMPolicy(m, noise_scale=temps[n]) for n, m in models.items()}
    spec = PairedSpec(env_fn, seeds=S3["seeds"], noise_banks=S3["banks"],
                      max_macro_steps=cfg.screening.max_macro_steps, task=cfg.task)  # fmt: skip
    r3 = paired_evaluate(policies, spec, out_path=folder / "work" / "study_s3.json")
    units = len(S3["seeds"]) * len(S3["banks"])
    s3 = {n: r3.success_rate(n) for n in models}
    gaps = {b: round(100 * (s3["teacher"] - s3[f"student_{b}"]), 2) for b in args.budgets}
    study = {
        "task": cfg.task,
        "teacher_gate": gate,
        "s2": {
            **S2,
            "successes": {n: {f"{s:g}": c for s, c in by.items()} for n, by in counts.items()},
        },  # fmt: skip
        "temperatures": temps,
        "s3": {**S3, "units": units, "success": s3},
        "gaps_pp": gaps,
        "wall_s": round(time.time() - t0, 1),
    }
    atomic_write_json(folder / "work" / "study.json", study)
    print(study)
    return study


if __name__ == "__main__":
    main()
