"""Exact-paired held-out evaluation (paper, "Exact-paired held-out evaluation").

Every evaluation *unit* is one ``(task, scene seed, noise bank)``. Within a
unit every policy starts from the same initial state (checked: the first
observations must hash equal) and every World Action Model policy consumes the
bank's locked noise for each chunk, so the released and adapted policies differ
only in their weights. Success is the task's own latched predicate. Tasks are
kept apart; units that share a scene seed are treated as one cluster by the
bootstrap, because the noise-bank runs of one scene are not independent scenes.

What runs where is a :class:`~torchrl_wamopd.evaluation.spec.PairedSpec`. Units run in
this process or sharded over worker processes (``PairedSpec.backend``, see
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

from torchrl_wamopd.evaluation.result import SCHEMA, PairedResult
from torchrl_wamopd.evaluation.runner import (
    UnitRunner,
    _as_tuple,
    _make_bank,
    _task_name,
    default_reset,
    policy_fingerprint,
)
from torchrl_wamopd.evaluation.spec import PairedSpec
from torchrl_wamopd.evaluation.workers import run_units_process, run_units_ray

__all__ = [
    "SCHEMA",
    "PairedResult",
    "PairedSpec",
    "default_reset",
    "paired_evaluate",
    "policy_fingerprint",
]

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
    "randomize",
)


def paired_evaluate(
    policies: Mapping[str, Any],
    spec: PairedSpec,
    *,
    reference: str | None = None,
    out_path: str | Path | None = None,
    cached: Sequence[str] = (),
    on_step: Callable[..., Any] | None = None,
    policy_ids: Mapping[str, str] | None = None,
) -> PairedResult:
    """Evaluate several policies on the exactly paired ``(task, seed, bank)`` units of ``spec``.

    For every unit and every policy the env is reset on the unit's scene seed;
    the first observations of all policies must be identical (else
    ``ValueError``). Before each policy call, a policy exposing
    ``noise_shapes`` (a ``WAMPolicy``) receives the bank's locked noise for the
    chunk -- ``bank.noise(seed=seed, role=..., chunk_index=k, shape=shape)`` for
    each of its noise keys -- under the same role for every policy, so paired
    policies consume identical noise. Other TorchRL policies are simply called. The
    episode runs until ``("next", "done")`` or ``spec.max_macro_steps``.

    With ``spec.cache`` (an :class:`~torchrl_wamopd.evaluation.cache.OutcomeCache`),
    the policies named in ``cached`` run only where the cache lacks one of their units
    and store their outcomes afterwards; every other policy always runs. Where only
    partly cached policies run (a cached baseline extended to more units), they run on
    just the scenes with a missing unit; where another policy runs too, they run beside
    it on every unit. The merged result lists all policies in the given order, and
    ``config["cached"]`` names those whose outcomes all came from the cache.

    Args:
        policies: ``name -> policy`` (callable on a TensorDict, writes ``"action"``), or
            a bare World Action Model (run as a ``WAMPolicy`` at its
            ``spec.noise_scales`` entry).
        spec: the :class:`~torchrl_wamopd.evaluation.spec.PairedSpec`: env factory,
            units, episode cap, noise, backend and workers, cache, progress, bootstrap.

    Keyword Args:
        reference: the policy others are compared against (default: the first).
        out_path: JSON file written after every unit; on start, finished units of a
            file with a matching config are reused (a mismatch raises). With
            ``spec.cache`` it holds the units of the policies that run (a rerun after
            an interruption evaluates only their unfinished units).
        cached: names of deterministic policies whose outcomes ``spec.cache`` keeps
            (e.g. the teacher and the released student); needs ``spec.cache``.
        on_step: called as ``on_step(task=, seed=, bank=, policy=, macro_step=,
            td=)`` after every env step (e.g. to collect plan frames); serial backend
            and no cache only.
        policy_ids: ``name -> id`` stored instead of the weight fingerprint (no cache).

    Returns:
        The :class:`PairedResult`.

    Raises:
        KeyError: ``reference``, a ``cached`` name or a ``policy_ids`` name is not a policy.
        ValueError: the policies' first observations differ on a unit, a resumed
            ``out_path`` holds another config, or a cached outcome started from
            another first observation than this run's.

    Examples:
        >>> from torchrl_wamopd.envs import ManiSkillEnv  # doctest: +SKIP
        >>> spec = PairedSpec(lambda: ManiSkillEnv("PickCube-v1", action_chunk=8),
        ...                   seeds=range(6), noise_banks=[0, 1])  # doctest: +SKIP
        >>> res = paired_evaluate({"released": pi0, "opd": pi1}, spec)  # doctest: +SKIP
        >>> print(res.to_markdown())  # doctest: +SKIP
        >>> from dataclasses import replace
        >>> same = paired_evaluate({"released": pi0, "opd": pi1},
        ...     replace(spec, backend="process", num_workers=2))  # doctest: +SKIP
    """
    if not isinstance(spec, PairedSpec):
        raise TypeError(f"paired_evaluate takes a PairedSpec as spec, got {type(spec).__name__}")
    if not policies:
        raise ValueError("paired_evaluate needs at least one policy")
    if isinstance(cached, str):
        raise TypeError(f"cached must be a sequence of policy names, got {cached!r}")
    policies = spec.policies(policies)
    if policy_ids is not None:
        if not isinstance(policy_ids, Mapping):
            raise TypeError(f"policy_ids must map policy names to ids, got {policy_ids!r}")
        unknown = sorted(set(policy_ids) - set(policies), key=str)
        if unknown:
            raise KeyError(
                f"policy_ids names {unknown}, which are not among the policies {list(policies)}"
            )
    if spec.cache is None:
        if cached:
            raise ValueError(f"cached={list(cached)} needs an outcome cache: set PairedSpec.cache")
        return _evaluate(
            policies, spec, reference=reference, out_path=out_path, on_step=on_step,
            policy_ids=policy_ids,
        )  # fmt: skip
    for name, value in (("on_step", on_step), ("policy_ids", policy_ids)):
        if value is not None:
            raise ValueError(
                f"paired_evaluate with PairedSpec.cache does not take {name}= "
                "(cached units do not run)"
            )
    from torchrl_wamopd.evaluation.cache import _with_cache

    return _with_cache(policies, spec, cached=cached, reference=reference, run_path=out_path)


def _evaluate(
    policies: Mapping[str, Any],
    spec: PairedSpec,
    *,
    reference: str | None,
    out_path: str | Path | None,
    on_step: Callable[..., Any] | None,
    policy_ids: Mapping[str, str] | None,
) -> PairedResult:
    """:func:`paired_evaluate` without an outcome cache: every policy runs on every unit."""
    from torchrl.envs.utils import ExplorationType

    if spec.backend != "serial" and on_step is not None:
        raise ValueError(
            f"on_step runs in the evaluating process; backend={spec.backend!r} runs units in "
            "workers, where its side effects would be lost: use backend='serial'"
        )
    names = list(policies)
    if reference is None:
        reference = names[0]
    if reference not in policies:
        raise KeyError(f"reference {reference!r} is not among the policies {names}")
    seeds = list(spec.seeds)
    task, max_macro_steps, noise_role = spec.task, spec.max_macro_steps, spec.noise_role
    fresh_scene, num_threads = spec.fresh_scene, spec.num_threads
    success_key, progress_key = spec.success_key, spec.progress_key
    exploration_type = (
        ExplorationType.DETERMINISTIC if spec.exploration_type is None else spec.exploration_type
    )
    reset_fn = default_reset if spec.reset_fn is None else spec.reset_fn
    env_fn, close_envs = spec.env_fn, spec.close_envs

    env_cache: dict[str, Any] = {}
    if isinstance(env_fn, Mapping):
        factories = dict(env_fn)
    else:
        if task is None:
            env = env_fn()
            task = _task_name(env)
            env_cache[task] = env
        factories = {task: env_fn}
    tasks = list(factories)

    bank_labels = []
    bank_objs: dict[Any, Any] = {}
    for b in spec.noise_banks:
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
            "seed": spec.bootstrap_seed,
            "num_resamples": spec.bootstrap_resamples,
            "cluster": spec.bootstrap_cluster,
            "confidence": 0.95,
        },
    }
    if spec.randomize is not None:  # (absent, not null, in unrandomised records)
        config["randomize"] = spec.randomize.to_dict()

    finished: dict[tuple, dict] = {}
    if out_path is not None and Path(out_path).is_file():
        old = PairedResult.from_json(Path(out_path))
        old.config.setdefault("fresh_scene", False)  # files from before the options
        old.config.setdefault("num_threads", None)
        diff = {
            k: (old.config.get(k), config.get(k))
            for k in _MATCHED_CONFIG
            if json.loads(json.dumps(old.config.get(k))) != json.loads(json.dumps(config.get(k)))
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
    if spec.progress_bar:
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
        "seed_fn": spec.seed_fn,
        "success_key": success_key,
        "progress_key": progress_key,
        "exploration_type": exploration_type,
        "on_step": on_step,
        "fresh_scene": bool(fresh_scene),
        "randomize": spec.randomize,
    }
    runner = None
    threads_before = torch.get_num_threads()
    try:
        if spec.backend == "serial":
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
            run = run_units_process if spec.backend == "process" else run_units_ray
            extra = {"start_method": spec.start_method} if spec.backend == "process" else {}
            extra["num_threads"] = 1 if num_threads is None else num_threads
            run(runner_kwargs, todo, num_workers=spec.num_workers, on_unit=on_unit, **extra)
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
