"""On-policy disagreement of a released student and of OPD-adapted students, side by side.

For each student: closed-loop roll-outs on scene seeds ``EVAL_SEED_BASE + first_seed + i``
x banks; on every context it visited, the normalised action MSE of its executed chunk
to the teacher's mean of K draws (and the plan MSE), via
:func:`torchrl_wamopd.evaluation.on_policy_disagreement`. Prints each student's value
and its ratio to the released student's, measured in the same run.

``--teacher-noise shared`` compares each chunk with the teacher's solve from the very
noise the student consumed (one draw): zero for the teacher against itself, and a
measure of how far the student's noise-to-action map is from the teacher's.

``--teacher-row`` adds the teacher itself as a "student" (its own many-step sampler
rolled out on the same units, its chunk against the mean of K *other* draws): the
disagreement of a policy that acts exactly like the teacher. A student at that level
differs from the teacher only by the teacher's own spread across noise draws
(``spread`` = the per-context variance across the K draws, ``floor`` = spread / K);
where the released student is already near it, no student that keeps sampling like
the teacher can cut the number much further.

Usage::

    python benchmarks/opd_disagreement.py --task PushCube-v1 --seeds 10 \\
        --adapters paper_s0=runs/opd/paper_s0/selected/adapters.safetensors
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from torchrl_wamopd.evaluation import on_policy_disagreement
from torchrl_wamopd.releases import Release
from torchrl_wamopd.workflows import EVAL_SEED_BASE, load_adapted


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", required=True)
    p.add_argument("--release", default=None, help="release folder (default: packaged)")
    p.add_argument("--adapters", nargs="*", default=[], help="NAME=PATH of OPD adapters")
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--first-seed", type=int, default=0, help="offset from EVAL_SEED_BASE")
    p.add_argument("--banks", type=int, nargs="+", default=[0])
    p.add_argument("--draws", type=int, default=4, help="teacher draws per context")
    p.add_argument("--teacher-row", action="store_true", help="add the teacher as a student")
    p.add_argument(
        "--teacher-noise",
        choices=("independent", "shared"),
        default="independent",
        help="shared: the teacher solves from the noise each student consumed (K = 1)",
    )
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    release = Release.load(args.task, path=args.release)
    horizon = release.horizon
    students = {"released": release.student}
    for spec in args.adapters:
        name, _, path = spec.partition("=")
        if not path:
            p.error(f"--adapters wants NAME=PATH, got {spec!r}")
        students[name] = load_adapted(args.task, path, release_path=args.release)
    if args.teacher_row:
        students["teacher"] = release.teacher
    base = EVAL_SEED_BASE + args.first_seed
    seeds = list(range(base, base + args.seeds))
    env_fn = release.env_fn(task=args.task)  # args.task: the task= of every roll-out below

    draws = 1 if args.teacher_noise == "shared" else args.draws
    out, ref = {}, None
    for name, model in students.items():
        t0 = time.time()
        d = on_policy_disagreement(model, release.teacher, env_fn, seeds, banks=args.banks,
                                   num_teacher_draws=draws, teacher_noise=args.teacher_noise,
                                   max_macro_steps=horizon,
                                   task=args.task)  # fmt: skip
        ref = d.action if ref is None else ref
        out[name] = {"action": d.action, "plan": d.plan, "contexts": d.num_contexts,
                     "action_floor": d.action_floor, "action_spread": d.action_spread,
                     "teacher_level": d.teacher_level,
                     "success_rate": d.success_rate, "vs_released": d.action / ref,
                     "wall_s": round(time.time() - t0, 1)}  # fmt: skip
        print(f"{args.task} {name:12s} action={d.action:.5f} plan={d.plan:.5f} "
              f"floor={d.action_floor} spread={d.action_spread} contexts={d.num_contexts} "
              f"success={d.success_rate:.2f} vs released={d.action / ref:.3f}", flush=True)  # fmt: skip
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
