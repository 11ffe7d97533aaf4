"""Held-out checks of a released pair (RELEASE_RULE.md §4); chooses nothing.

Teacher and student, each at its card temperature, on 160 held-out units (scenes
1000000-1000079 x banks 0, 1): success, exact McNemar p, scene-cluster bootstrap CI.
Writes ``<folder>/heldout/paired.json`` and prints the comparison::

    .venv/bin/python experiments/releases_gen2/heldout.py runs/gen2/PushCube-v1-final
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from torchrl_wamopd.evaluation import paired_evaluate
from torchrl_wamopd.releases import Release


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("folder", type=Path)
    p.add_argument("--scenes", type=int, default=80)
    p.add_argument("--banks", type=int, nargs="+", default=[0, 1])
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    rel = Release.load(args.folder)
    policies = {"student": rel.policy("student"), "teacher": rel.policy("teacher")}
    out_dir = args.folder / "heldout"
    out_dir.mkdir(exist_ok=True)
    result = paired_evaluate(policies, rel.env_fn(), seeds=list(range(1_000_000, 1_000_000 + args.scenes)),
                             noise_banks=args.banks, max_macro_steps=rel.horizon, task=rel.task,
                             reference="student", out_path=out_dir / "paired.json")  # fmt: skip
    summary = {
        "task": rel.task,
        "units": len(result.units),
        "noise_scales": {r: rel.noise_scale(r) for r in ("teacher", "student")},
        "success": {n: result.success_rate(n) for n in policies},
        "teacher_vs_student": result.compare("teacher"),
    }
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=1))
    return summary


if __name__ == "__main__":
    main()
