"""Scene rebuilds with and without the frozen imports, side by side in one process.

ManiSkill runs a full ``gc.collect()`` whenever it clears a scene: at every env
build and close, and at the reconfiguring reset the paired evaluation runs before
each episode (``evaluation.runner.rebuild_scene``). This script builds the packaged
release's env once, then times, in interleaved rounds, ``rebuild_scene`` and a full
env build + close, with every live object tracked by the collector (``thawed``) and
with them in its permanent generation (``frozen``: what
``utils.gc_freeze.freeze_long_lived`` does at the start of every ``wamopd`` command,
evaluation worker and test session). It prints the median seconds of each and the
ratio, and checks that both rebuild the same first observation.

    OMP_NUM_THREADS=1 taskset -c 1 .venv/bin/python benchmarks/scene_rebuild.py
"""

from __future__ import annotations

import argparse
import gc
import statistics
import time

import torch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="PushCube-v1")
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds")
    parser.add_argument("--rebuilds", type=int, default=4, help="scene rebuilds per round")
    args = parser.parse_args()
    torch.set_num_threads(1)

    from torchrl_wamopd.evaluation.runner import default_reset, rebuild_scene
    from torchrl_wamopd.releases import Release
    from torchrl_wamopd.utils.gc_freeze import import_lazy

    import_lazy()
    release = Release.load(args.task)
    make_env = release.env_fn()
    env = make_env()
    env.reset()
    print(f"objects tracked by the collector: {len(gc.get_objects())}", flush=True)

    def first_obs(seed: int) -> torch.Tensor:
        rebuild_scene(env, seed)
        return default_reset(env, seed)["pixels"].clone()

    times: dict[str, dict[str, list[float]]] = {
        mode: {"rebuild": [], "build_close": []} for mode in ("thawed", "frozen")
    }
    obs = {}
    for r in range(args.rounds):
        for mode in ("thawed", "frozen"):
            gc.collect()
            if mode == "frozen":
                gc.freeze()
            for i in range(args.rebuilds):
                start = time.perf_counter()
                rebuild_scene(env, 1000 + i)
                times[mode]["rebuild"].append(time.perf_counter() - start)
            start = time.perf_counter()
            make_env().close()
            times[mode]["build_close"].append(time.perf_counter() - start)
            if r == 0:
                obs[mode] = first_obs(1000)
            if mode == "frozen":
                gc.unfreeze()
        print(f"... round {r + 1}/{args.rounds}", flush=True)
    env.close()

    print(f"\n{args.task}, median seconds over {args.rounds} rounds (1 torch thread)\n")
    print("| operation | thawed | frozen | frozen / thawed |")
    print("|---|---|---|---|")
    for op in ("rebuild", "build_close"):
        thawed = statistics.median(times["thawed"][op])
        frozen = statistics.median(times["frozen"][op])
        print(f"| {op} | {thawed:.3f} | {frozen:.3f} | {frozen / thawed:.2f} |")
    same = torch.equal(obs["thawed"], obs["frozen"])
    print(f"\nfirst observation after a rebuild identical both ways: {same}")


if __name__ == "__main__":
    main()
