"""Paired-evaluation throughput: 1 vs N worker processes (and Ray actors), in one run.

Evaluates the released (student, teacher) pair of a task exactly paired, once with
``backend="process", num_workers=1`` and once per requested worker count and backend
(``--backends process ray``), on the same units, and prints units/s for each, the
ratio to one worker process, and whether the per-unit outcomes are identical (they
must be). Two rates are printed:

* ``total``: units / wall time of the whole ``paired_evaluate`` call, worker start-up
  (importing ManiSkill, building the env) included -- what a user waits for;
* ``steady``: units finished after the first one / time from the first finished unit
  to the last -- the rate once the workers are up.

The 1-worker run goes first, so it also pays for starting the fork server (the torch
stack is imported once there); that is part of what a first call costs. The Ray rows
run on one local cluster started before them (its start-up time is printed apart);
each row starts its own actors, which is in ``total``.

Run:  python benchmarks/eval_workers.py --task PushCube-v1 --seeds 4 --workers 1 2 \
          --backends process ray
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import threading
import time
from pathlib import Path


def _watch(path: Path, stamps: list, stop: threading.Event) -> None:
    """Record when the resume file gains units (each finished unit is written at once)."""
    seen = 0
    while not stop.is_set():
        try:
            n = len(json.loads(path.read_text())["units"])
        except (OSError, ValueError, KeyError):
            n = seen
        if n > seen:
            stamps.extend([time.perf_counter()] * (n - seen))
            seen = n
        time.sleep(0.05)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="PushCube-v1")
    parser.add_argument("--seeds", type=int, default=4, help="scene seeds (x 2 banks)")
    parser.add_argument("--max-macro-steps", type=int, default=8)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--backends", nargs="+", default=["process"], choices=["process", "ray"])
    parser.add_argument("--json", default=None, help="also write the numbers here")
    args = parser.parse_args()

    import torch

    torch.set_num_threads(1)
    from torchrl_wamopd.evaluation import PairedSpec, paired_evaluate
    from torchrl_wamopd.modules import WAMPolicy
    from torchrl_wamopd.trainers import load_released
    from torchrl_wamopd.transforms import make_wam_env
    from torchrl_wamopd.workflows import EVAL_SEED_BASE

    student, teacher, codec, _ = load_released(args.task)
    cfg, task, steps = student.config, args.task, args.max_macro_steps

    def env_fn():
        return make_wam_env(task, codec=codec, config=cfg, max_macro_steps=steps)

    policies = {"released": WAMPolicy(student), "teacher": WAMPolicy(teacher)}
    seeds = list(range(EVAL_SEED_BASE, EVAL_SEED_BASE + args.seeds))
    banks = [0, 1]
    n_units = len(seeds) * len(banks)
    rows, outcomes = [], {}
    runs = [("process", 1), *[("process", w) for w in args.workers if w != 1]]
    runs += [("ray", w) for w in args.workers if "ray" in args.backends]
    if "process" not in args.backends:
        runs = [runs[0], *[r for r in runs if r[0] == "ray"]]  # the baseline stays
    ray_start = None
    for backend, workers in runs:
        if backend == "ray" and ray_start is None:
            from torchrl_wamopd.utils.ray_utils import init_ray

            t = time.perf_counter()
            init_ray(num_cpus=max(args.workers))
            ray_start = time.perf_counter() - t
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "paired.json"
            stamps: list[float] = []
            stop = threading.Event()
            watcher = threading.Thread(target=_watch, args=(out, stamps, stop), daemon=True)
            watcher.start()
            t0 = time.perf_counter()
            spec = PairedSpec(
                env_fn,
                task=task,
                seeds=seeds,
                noise_banks=banks,
                max_macro_steps=steps,
                progress_bar=False,
                backend=backend,
                num_workers=workers,
                bootstrap_resamples=100,
            )
            res = paired_evaluate(policies, spec, out_path=out)
            wall = time.perf_counter() - t0
            stop.set()
            watcher.join()
        steady = (len(stamps) - 1) / (stamps[-1] - stamps[0]) if len(stamps) > 1 else None
        outcomes[(backend, workers)] = [
            {p: {k: v for k, v in o.items() if k != "wall_s"} for p, o in u["outcomes"].items()}
            for u in res.units
        ]
        rows.append({"backend": backend, "workers": workers, "wall_s": wall,
                     "total": n_units / wall, "steady": steady})  # fmt: skip
    base = rows[0]
    print(f"{task}: {n_units} units ({len(seeds)} seeds x 2 banks), 2 policies (released + "
          f"teacher), {steps} macro-steps; cpus={os.cpu_count()}, "
          f"load average {os.getloadavg()[0]:.2f}")  # fmt: skip
    if ray_start is not None:
        print(f"Ray local cluster start-up: {ray_start:.1f} s (not in the rows)")
    print("backend | workers | wall s | units/s total | x1 | units/s steady | x1")
    for r in rows:
        st = "n/a" if r["steady"] is None else f"{r['steady']:.3f}"
        sx = (
            "n/a"
            if r["steady"] is None or base["steady"] is None
            else f"{r['steady'] / base['steady']:.2f}"
        )
        print(f"{r['backend']} | {r['workers']} | {r['wall_s']:.1f} | {r['total']:.3f} | "
              f"{r['total'] / base['total']:.2f} | {st} | {sx}")  # fmt: skip
    same = all(o == outcomes[("process", 1)] for o in outcomes.values())
    print(f"per-unit outcomes identical across backends and worker counts: {same}")
    if args.json:
        Path(args.json).write_text(
            json.dumps({"rows": rows, "identical": same, "ray_start_s": ray_start}, indent=1)
        )
    if not same:
        raise SystemExit("per-unit outcomes differ between backends / worker counts")


if __name__ == "__main__":
    main()
