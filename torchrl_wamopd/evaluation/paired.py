"""Exact-paired held-out evaluation (paper, "Exact-paired held-out evaluation").

Every evaluation *unit* is one ``(task, scene seed, noise bank)``. Within a
unit every policy starts from the same initial state (checked: the first
observations must hash equal) and every World Action Model policy consumes the
bank's locked noise for each chunk, so the released and adapted policies differ
only in their weights. Success is the task's own latched predicate. Tasks are
kept apart; units that share a scene seed are treated as one cluster by the
bootstrap, because the noise-bank runs of one scene are not independent scenes.

Units run in this process or sharded over worker processes (``backend=``, see
:mod:`~torchrl_wamopd.evaluation.workers`); the per-unit outcomes are the same. The
result is a :class:`~torchrl_wamopd.evaluation.result.PairedResult`; the episode
runner is :mod:`~torchrl_wamopd.evaluation.runner`.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from torchrl_wamopd.evaluation.result import SCHEMA, PairedResult
from torchrl_wamopd.evaluation.runner import (
    UnitRunner,
    _as_tuple,
    _make_bank,
    _task_name,
    default_reset,
    policy_fingerprint,
)
from torchrl_wamopd.evaluation.workers import BACKENDS, run_units_process, run_units_ray

__all__ = ["SCHEMA", "PairedResult", "default_reset", "paired_evaluate", "policy_fingerprint"]

# Config entries that decide what a unit *is*; a resumed file must match them.
_MATCHED_CONFIG = (
    "tasks",
    "policies",
    "seeds",
    "banks",
    "max_macro_steps",
    "noise_role",
    "policy_fingerprints",
    "fresh_scene",
    "num_threads",
)


def paired_evaluate(
    policies: Mapping[str, Any],
    env_fn: Callable[[], Any] | Mapping[str, Callable[[], Any]],
    *,
    seeds: Sequence[int],
    noise_banks: Sequence[Any],
    max_macro_steps: int | None = None,
    task: str | None = None,
    reference: str | None = None,
    out_path: str | Path | None = None,
    noise_role: str | None = None,
    bootstrap_seed: int = 0,
    bootstrap_resamples: int = 10_000,
    bootstrap_cluster: str = "seed",
    reset_fn: Callable[[Any, int], TensorDictBase] | None = None,
    seed_fn: Callable[[str, int], int] | None = None,
    success_key: NestedKey = ("info", "success"),
    progress_key: NestedKey = ("info", "progress"),
    exploration_type: Any = None,
    on_step: Callable[..., Any] | None = None,
    policy_ids: Mapping[str, str] | None = None,
    progress_bar: bool = True,
    close_envs: bool = True,
    backend: str = "serial",
    num_workers: int = 1,
    start_method: str = "forkserver",
    fresh_scene: bool = True,
    num_threads: int | None = 1,
) -> PairedResult:
    """Evaluate several policies on exactly paired ``(task, seed, bank)`` units.

    For every unit and every policy the env is reset on the unit's scene seed;
    the first observations of all policies must be identical (else
    ``ValueError``). Before each policy call, a policy exposing
    ``noise_shapes`` (a ``WAMPolicy``) receives the bank's locked noise for the
    chunk -- ``bank.noise(seed=seed, role=..., chunk_index=k, shape=shape)`` for
    each of its noise keys -- under the same role for every policy, so paired
    policies consume identical noise. Other TorchRL policies are simply called. The
    episode runs until ``("next", "done")`` or ``max_macro_steps``.

    Args:
        policies: ``name -> policy`` (callable on a TensorDict, writes ``"action"``).
        env_fn: a factory returning a TorchRL env (``batch_size`` with one
            element), or ``task -> factory`` to evaluate several tasks (kept
            separate in the result).
        seeds: held-out scene seeds.
        noise_banks: bank ids (``LockedNoiseBank(task, id)`` is built when a
            policy needs noise) or bank objects with a ``bank_id``.
        max_macro_steps: cap on policy calls per episode (``None``: until done).
        task: task name for a single factory (default: read from the env).
        reference: the policy others are compared against (default: the first).
        out_path: JSON file written after every unit; on start, finished units
            of a file with a matching config are reused (a mismatch raises).
        noise_role: prefix of the noise-bank role shared by all policies. The
            role is the noise key's last element (``"video"``, ``"action"``,
            as in ``LockedNoiseBank.batch``), or ``f"{noise_role}/{stream}"``.
        bootstrap_seed, bootstrap_resamples, bootstrap_cluster: paired
            bootstrap settings (``cluster="seed"`` keeps the banks of a scene
            together; ``"unit"`` treats units as independent).
        reset_fn: ``(env, seed) -> reset TensorDict``; default puts
            ``"scene_seed"`` in the reset TensorDict.
        seed_fn: ``(policy name, unit seed) -> seed actually reset on``. A test
            hook: perturbing one policy's seed must trip the equality check.
        success_key, progress_key: keys under ``"next"`` of the latched success
            flag and of the task progress (NaN or absent: recorded as ``None``).
        exploration_type: TorchRL exploration type during calls (default
            ``DETERMINISTIC``).
        on_step: called as ``on_step(task=, seed=, bank=, policy=, macro_step=,
            td=)`` after every env step (e.g. to collect plan frames).
        policy_ids: ``name -> id`` stored instead of the weight fingerprint.
        progress_bar: show a tqdm bar over units.
        close_envs: close the envs built from ``env_fn`` at the end.
        backend: where units run: ``"serial"`` (this process), ``"process"``
            (``num_workers`` worker processes, see
            :mod:`~torchrl_wamopd.evaluation.workers`) or ``"ray"`` (``num_workers`` Ray
            actors on the running cluster, else on a local one started for the call by
            :func:`~torchrl_wamopd.utils.ray_utils.init_ray`; needs
            ``pip install -e ".[ray]"``). Per-unit outcomes do not depend on it: a unit's
            outcomes depend only on its scene seed and locked noise. Parallel backends
            ship the policies, ``env_fn``, ``reset_fn`` and ``seed_fn`` to the workers
            with cloudpickle (closures work), run torch on one thread per worker and
            do not take ``on_step`` (its side effects would stay in the workers).
        num_workers: worker processes / actors of a parallel backend (``1`` with
            ``"serial"``).
        fresh_scene: rebuild a ManiSkill env's physics scene before every episode
            (``reset(options={"reconfigure": True})``, about 0.9 s). ManiSkill's CPU
            simulation otherwise carries state across seeded resets, so an episode
            would depend on the episodes the env ran before it: the policies of a unit
            would not be exactly paired, and serial and parallel runs would differ.
            ``False`` is the faster, history-dependent behaviour of results written
            before this option (their files read as ``fresh_scene=False``). Envs that
            wrap no ManiSkill env are simply reset.
        num_threads: torch intra-op threads while units run (restored afterwards;
            every worker uses it too). The thread count changes the order of float
            reductions, hence trajectories: ``1`` (default) makes the serial run equal
            to the workers' bit for bit. ``None`` leaves torch's setting as it is (the
            behaviour of files written before this option; workers then use 1).
        start_method: ``"forkserver"`` or ``"spawn"`` for ``backend="process"``
            (``fork`` hangs with SAPIEN). Scripts must guard their entry point with
            ``if __name__ == "__main__":``.

    Returns:
        The :class:`PairedResult`.

    Examples:
        >>> from torchrl_wamopd.envs import ManiSkillEnv  # doctest: +SKIP
        >>> res = paired_evaluate({"released": pi0, "opd": pi1},
        ...                       lambda: ManiSkillEnv("PickCube-v1", action_chunk=8),
        ...                       seeds=range(6), noise_banks=[0, 1])  # doctest: +SKIP
        >>> print(res.to_markdown())  # doctest: +SKIP
        >>> same = paired_evaluate({"released": pi0, "opd": pi1}, env_fn, seeds=range(6),
        ...                        noise_banks=[0, 1], backend="process",
        ...                        num_workers=2)  # doctest: +SKIP
    """
    from torchrl.envs.utils import ExplorationType

    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if not isinstance(num_workers, int) or num_workers < 1:
        raise ValueError(f"num_workers must be an int >= 1, got {num_workers!r}")
    if backend == "serial" and num_workers != 1:
        raise ValueError(
            f"backend='serial' runs in this process; num_workers={num_workers} needs "
            "backend='process' (or 'ray')"
        )
    if backend != "serial" and on_step is not None:
        raise ValueError(
            f"on_step runs in the evaluating process; backend={backend!r} runs units in "
            "workers, where its side effects would be lost: use backend='serial'"
        )
    if num_threads is not None and (not isinstance(num_threads, int) or num_threads < 1):
        raise ValueError(f"num_threads must be None or an int >= 1, got {num_threads!r}")
    if not policies:
        raise ValueError("paired_evaluate needs at least one policy")
    names = list(policies)
    if reference is None:
        reference = names[0]
    if reference not in policies:
        raise KeyError(f"reference {reference!r} is not among the policies {names}")
    seeds = [int(s) for s in seeds]
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be non-empty and distinct, got {seeds}")
    if not noise_banks:
        raise ValueError("noise_banks must be non-empty")
    if max_macro_steps is not None and max_macro_steps < 1:
        raise ValueError(f"max_macro_steps must be >= 1 or None, got {max_macro_steps}")
    exploration_type = (
        ExplorationType.DETERMINISTIC if exploration_type is None else exploration_type
    )
    reset_fn = default_reset if reset_fn is None else reset_fn

    env_cache: dict[str, Any] = {}
    if isinstance(env_fn, Mapping):
        factories = dict(env_fn)
        if task is not None:
            raise ValueError("pass task= only with a single env factory")
    else:
        if task is None:
            env = env_fn()
            task = _task_name(env)
            env_cache[task] = env
        factories = {task: env_fn}
    tasks = list(factories)

    bank_labels = []
    bank_objs: dict[Any, Any] = {}
    for b in noise_banks:
        label, obj = _make_bank(tasks[0], b)
        bank_labels.append(label)
        bank_objs[label] = obj
    if len(set(map(str, bank_labels))) != len(bank_labels):
        raise ValueError(f"noise bank ids must be distinct, got {bank_labels}")

    fingerprints = {
        n: (str(policy_ids[n]) if policy_ids and n in policy_ids else policy_fingerprint(p))
        for n, p in policies.items()
    }
    config = {
        "tasks": tasks,
        "policies": names,
        "reference": reference,
        "seeds": seeds,
        "banks": bank_labels,
        "max_macro_steps": max_macro_steps,
        "noise_role": noise_role,
        "policy_fingerprints": fingerprints,
        "fresh_scene": bool(fresh_scene),
        "num_threads": num_threads,
        "success_key": list(_as_tuple(success_key)),
        "progress_key": list(_as_tuple(progress_key)),
        "bootstrap": {
            "seed": int(bootstrap_seed),
            "num_resamples": int(bootstrap_resamples),
            "cluster": bootstrap_cluster,
            "confidence": 0.95,
        },
    }

    finished: dict[tuple, dict] = {}
    if out_path is not None and Path(out_path).is_file():
        old = PairedResult.from_json(Path(out_path))
        old.config.setdefault("fresh_scene", False)  # files from before the options
        old.config.setdefault("num_threads", None)
        diff = {
            k: (old.config.get(k), config[k])
            for k in _MATCHED_CONFIG
            if json.loads(json.dumps(old.config.get(k))) != json.loads(json.dumps(config[k]))
        }
        if diff:
            detail = "; ".join(f"{k}: file has {a!r}, now {b!r}" for k, (a, b) in diff.items())
            raise ValueError(
                f"{out_path} holds an evaluation with a different config ({detail}); "
                "use another out_path or delete the file"
            )
        for u in old.units:
            finished[_unit_key(u["task"], u["seed"], u["bank"])] = u

    plan = [(t, s, b) for t in tasks for s in seeds for b in bank_labels]
    todo = [u for u in plan if _unit_key(*u) not in finished]
    bar = None
    if progress_bar:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(plan), desc="paired eval", unit="unit", initial=len(plan) - len(todo))

    def in_plan_order() -> list[dict]:
        return [finished[k] for k in map(lambda u: _unit_key(*u), plan) if k in finished]

    def on_unit(unit: dict) -> None:
        finished[_unit_key(unit["task"], unit["seed"], unit["bank"])] = unit
        if out_path is not None:
            # every finished unit is on disk before the next one is awaited (resume)
            PairedResult(config, in_plan_order()).to_json(out_path, summary=False)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(
                {
                    n: sum(bool(u["outcomes"][n]["success"]) for u in finished.values())
                    for n in names
                }
            )

    runner_kwargs = {
        "policies": policies,
        "factories": factories,
        "banks": bank_objs,
        "max_macro_steps": max_macro_steps,
        "noise_role": noise_role,
        "reset_fn": reset_fn,
        "seed_fn": seed_fn,
        "success_key": success_key,
        "progress_key": progress_key,
        "exploration_type": exploration_type,
        "on_step": on_step,
        "fresh_scene": bool(fresh_scene),
    }
    runner = None
    threads_before = torch.get_num_threads()
    try:
        if backend == "serial":
            if num_threads is not None:
                torch.set_num_threads(num_threads)
            runner = UnitRunner(**runner_kwargs, envs=env_cache)
            env_cache.clear()  # the runner holds (and closes) them now
            for t, s, b in todo:
                on_unit(runner.run(t, s, b))
        else:
            # the workers build their own envs; one built here only to read the task name
            # would hold memory for nothing
            for e in env_cache.values() if close_envs else ():
                _close(e)
            env_cache.clear()
            run = run_units_process if backend == "process" else run_units_ray
            extra = {"start_method": start_method} if backend == "process" else {}
            extra["num_threads"] = 1 if num_threads is None else num_threads
            run(runner_kwargs, todo, num_workers=num_workers, on_unit=on_unit, **extra)
    finally:
        torch.set_num_threads(threads_before)
        if bar is not None:
            bar.close()
        if close_envs:
            if runner is not None:
                runner.close()
            for e in env_cache.values():
                _close(e)
    result = PairedResult(config, in_plan_order())
    if out_path is not None:
        result.to_json(out_path)
    return result


def _unit_key(task: str, seed: int, bank: Any) -> tuple:
    return (task, int(seed), str(bank))


def _close(env: Any) -> None:
    close = getattr(env, "close", None)
    if close is not None:
        try:
            close()
        except Exception:  # noqa: BLE001 -- closing is best effort
            pass
