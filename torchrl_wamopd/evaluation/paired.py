"""Exact-paired held-out evaluation (paper, "Exact-paired held-out evaluation").

Every evaluation *unit* is one ``(task, scene seed, noise bank)``. Within a
unit every policy starts from the same initial state (checked: the first
observations must hash equal) and every World Action Model policy consumes the
bank's locked noise for each chunk, so the released and adapted policies differ
only in their weights. Success is the task's own latched predicate. Tasks are
kept apart; units that share a scene seed are treated as one cluster by the
bootstrap, because the noise-bank runs of one scene are not independent scenes.

The result, :class:`PairedResult`, is plain data (JSON round-trip) with the
statistics of :mod:`torchrl_wamopd.evaluation.statistics` and the figures of
:mod:`torchrl_wamopd.evaluation.plots` on top.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey

from torchrl_wamopd.evaluation.plots import plot_success_bars
from torchrl_wamopd.evaluation.statistics import (
    clopper_pearson,
    discordant_counts,
    mcnemar_exact,
    paired_bootstrap_ci,
)

__all__ = ["PairedResult", "paired_evaluate", "policy_fingerprint"]

SCHEMA = "torchrl_wamopd.paired_evaluation/v1"
_OUTCOME_FIELDS = ("success", "progress", "macro_steps", "return", "wall_s", "first_obs_sha256")
# Config entries that decide what a unit *is*; a resumed file must match them.
_MATCHED_CONFIG = (
    "tasks",
    "policies",
    "seeds",
    "banks",
    "max_macro_steps",
    "noise_role",
    "policy_fingerprints",
)
_DEFAULT_BOOTSTRAP = {"seed": 0, "num_resamples": 10_000, "cluster": "seed", "confidence": 0.95}


# ----------------------------------------------------------------------------- result


class PairedResult:
    """Per-unit outcomes of an exact-paired evaluation, with honest statistics.

    Args:
        config: what was evaluated (tasks, policies, seeds, banks, ...; see
            :func:`paired_evaluate`). Must name a ``"reference"`` policy.
        units: one dict per unit: ``{"task", "seed", "bank", "outcomes": {policy:
            {"success", "progress", "macro_steps", "return", "wall_s",
            "first_obs_sha256"}}}``.

    Examples:
        >>> units = [
        ...     {"task": "T", "seed": s, "bank": b, "outcomes": {
        ...         "released": {"success": False}, "opd": {"success": s < 2}}}
        ...     for s in range(3) for b in range(2)]
        >>> r = PairedResult({"reference": "released", "policies": ["released", "opd"]}, units)
        >>> r.success_rate("opd", task="T")
        0.6666666666666666
        >>> c = r.compare("opd", task="T")
        >>> c["difference"], c["discordant_better"], c["discordant_worse"], c["mcnemar_p"]
        (0.6666666666666666, 4, 0, 0.125)
        >>> PairedResult.from_json(r.to_json()).compare("opd", task="T") == c
        True
    """

    def __init__(self, config: Mapping[str, Any], units: Sequence[Mapping[str, Any]]):
        config = dict(config)
        units = [dict(u) for u in units]
        for i, u in enumerate(units):
            for key in ("task", "seed", "bank", "outcomes"):
                if key not in u:
                    raise KeyError(f"unit {i} has no {key!r} entry")
        if "policies" not in config:
            seen: list[str] = []
            for u in units:
                seen += [p for p in u["outcomes"] if p not in seen]
            config["policies"] = seen
        if "tasks" not in config:
            config["tasks"] = list(dict.fromkeys(u["task"] for u in units))
        config.setdefault("reference", config["policies"][0] if config["policies"] else None)
        if config["reference"] not in config["policies"]:
            raise KeyError(
                f"reference policy {config['reference']!r} is not among {config['policies']}"
            )
        config["bootstrap"] = {**_DEFAULT_BOOTSTRAP, **dict(config.get("bootstrap", {}))}
        for i, u in enumerate(units):
            missing = [p for p in config["policies"] if p not in u["outcomes"]]
            if missing:
                raise KeyError(f"unit {i} (seed={u['seed']}, bank={u['bank']}) lacks {missing}")
        self.config = config
        self.units = units

    # --- views
    @property
    def policies(self) -> list[str]:
        """Policy names, in evaluation order."""
        return list(self.config["policies"])

    @property
    def reference(self) -> str:
        """The policy others are compared against."""
        return self.config["reference"]

    @property
    def tasks(self) -> list[str]:
        """Tasks, in evaluation order (each is reported separately)."""
        return list(self.config["tasks"])

    def _task_units(self, task: str | None) -> list[dict]:
        if task is None:
            if len(self.tasks) != 1:
                raise ValueError(
                    f"this result holds tasks {self.tasks}; pass task= (tasks are never pooled)"
                )
            task = self.tasks[0]
        units = [u for u in self.units if u["task"] == task]
        if not units:
            raise KeyError(f"no units for task {task!r}; tasks: {self.tasks}")
        return units

    def outcomes(self, policy: str, field: str = "success", *, task: str | None = None) -> list:
        """Per-unit values of one outcome field for one policy, in unit order."""
        if policy not in self.policies:
            raise KeyError(f"unknown policy {policy!r}; policies: {self.policies}")
        return [u["outcomes"][policy].get(field) for u in self._task_units(task)]

    def success_rate(self, policy: str, *, task: str | None = None) -> float:
        """Fraction of the task's units where ``policy`` succeeded."""
        s = self.outcomes(policy, "success", task=task)
        return sum(bool(x) for x in s) / len(s)

    def compare(
        self, policy: str, *, task: str | None = None, reference: str | None = None
    ) -> dict[str, Any]:
        """Paired comparison of ``policy`` against the reference on one task.

        Returns a dict with the unit / scene counts, both success rates, the
        difference (rate units), the per-unit differences, the discordant
        counts, the exact McNemar p-value and the paired bootstrap CI
        (settings from ``config["bootstrap"]``: explicit seed; ``cluster="seed"``
        resamples scene seeds, ``"unit"`` resamples units).
        """
        reference = self.reference if reference is None else reference
        units = self._task_units(task)
        ref = [bool(x) for x in self.outcomes(reference, task=units[0]["task"])]
        oth = [bool(x) for x in self.outcomes(policy, task=units[0]["task"])]
        b, c = discordant_counts(ref, oth)
        boot = self.config["bootstrap"]
        if boot["cluster"] not in ("seed", "unit"):
            raise ValueError(f"bootstrap cluster must be 'seed' or 'unit', got {boot['cluster']!r}")
        clusters = [u["seed"] for u in units] if boot["cluster"] == "seed" else None
        lo, hi = paired_bootstrap_ci(
            ref,
            oth,
            clusters=clusters,
            num_resamples=int(boot["num_resamples"]),
            confidence=float(boot["confidence"]),
            seed=int(boot["seed"]),
        )
        n = len(units)
        return {
            "policy": policy,
            "reference": reference,
            "n_units": n,
            "n_scenes": len({u["seed"] for u in units}),
            "reference_rate": sum(ref) / n,
            "rate": sum(oth) / n,
            "difference": (sum(oth) - sum(ref)) / n,
            "unit_differences": [int(o) - int(r) for r, o in zip(ref, oth)],
            "discordant_better": b,
            "discordant_worse": c,
            "mcnemar_p": mcnemar_exact(ref, oth),
            "ci_low": lo,
            "ci_high": hi,
        }

    def summary(self) -> dict[str, dict[str, Any]]:
        """Per-task statistics: per-policy rates (exact CIs) and paired comparisons."""
        out: dict[str, dict[str, Any]] = {}
        conf = float(self.config["bootstrap"]["confidence"])
        for task in self.tasks:
            units = [u for u in self.units if u["task"] == task]
            if not units:
                continue
            pols = {}
            for p in self.policies:
                succ = [bool(u["outcomes"][p].get("success")) for u in units]
                lo, hi = clopper_pearson(sum(succ), len(succ), confidence=conf)
                prog = [u["outcomes"][p].get("progress") for u in units]
                prog = [x for x in prog if x is not None]
                rets = [u["outcomes"][p].get("return") for u in units]
                rets = [x for x in rets if x is not None]
                steps = [u["outcomes"][p].get("macro_steps") for u in units]
                steps = [x for x in steps if x is not None]
                pols[p] = {
                    "successes": sum(succ),
                    "success_rate": sum(succ) / len(succ),
                    "ci_low": lo,
                    "ci_high": hi,
                    "mean_progress": sum(prog) / len(prog) if prog else None,
                    "mean_return": sum(rets) / len(rets) if rets else None,
                    "mean_macro_steps": sum(steps) / len(steps) if steps else None,
                }
            out[task] = {
                "n_units": len(units),
                "n_scenes": len({u["seed"] for u in units}),
                "n_banks": len({str(u["bank"]) for u in units}),
                "reference": self.reference,
                "policies": pols,
                "comparisons": {
                    p: self.compare(p, task=task) for p in self.policies if p != self.reference
                },
            }
        return out

    # --- reports
    def to_markdown(self) -> str:
        """A table shaped like the paper's Table 1 plus the paired tests.

        ``Task | <policy columns> | Improvement | Units``, then one row per
        (task, compared policy) with discordant counts, exact McNemar p and the
        bootstrap CI. Percentage-point changes are computed within task.
        """
        summ = self.summary()
        others = [p for p in self.policies if p != self.reference]
        head = ["Task", *self.policies]
        head += ["Improvement" if len(others) == 1 else f"Improvement ({p})" for p in others] + [
            "Units"
        ]
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for task, s in summ.items():
            best = max(st["success_rate"] for st in s["policies"].values())
            cells = [task]
            for p in self.policies:
                st = s["policies"][p]
                rate = f"{100 * st['success_rate']:.1f}%"
                if st["success_rate"] == best and best > 0 and len(self.policies) > 1:
                    rate = f"**{rate}**"
                cells.append(f"{rate} ({st['successes']}/{s['n_units']})")
            cells += [f"{100 * s['comparisons'][p]['difference']:+.1f} pp" for p in others]
            cells.append(f"{s['n_units']} ({s['n_scenes']} seeds x {s['n_banks']} banks)")
            lines.append("| " + " | ".join(cells) + " |")
        boot = self.config["bootstrap"]
        conf = int(round(100 * float(boot["confidence"])))
        lines += [
            "",
            f"| Task | Comparison | Difference | Discordant (+/-) | Exact McNemar p | {conf}% paired bootstrap CI |",
            "|---|---|---|---|---|---|",
        ]
        for task, s in summ.items():
            for p in others:
                c = s["comparisons"][p]
                lines.append(
                    f"| {task} | {p} vs {self.reference} | {100 * c['difference']:+.1f} pp | "
                    f"{c['discordant_better']}/{c['discordant_worse']} | {c['mcnemar_p']:.4g} | "
                    f"[{100 * c['ci_low']:+.1f}, {100 * c['ci_high']:+.1f}] pp |"
                )
        lines += [
            "",
            f"Tasks are reported separately. Bootstrap: {boot['num_resamples']} resamples of "
            f"{'scene seeds (the banks of one scene stay together)' if boot['cluster'] == 'seed' else 'units'}"
            f", seed {boot['seed']}. Units sharing a scene seed are not independent scene samples.",
        ]
        return "\n".join(lines) + "\n"

    def to_dict(self) -> dict[str, Any]:
        """The JSON-ready form: schema tag, config, units and a derived summary."""
        return {
            "schema": SCHEMA,
            "config": self.config,
            "units": self.units,
            "summary": self.summary() if self.units else {},
        }

    def to_json(self, path: str | Path | None = None) -> str:
        """Serialise to JSON (and write it to ``path`` when given, atomically)."""
        text = json.dumps(self.to_dict(), indent=1, allow_nan=False)
        if path is not None:
            _atomic_write(Path(path), text)
        return text

    @classmethod
    def from_json(cls, source: str | Path) -> PairedResult:
        """Load from a JSON string or a path to a JSON file (the summary is recomputed)."""
        text = str(source)
        if not text.lstrip().startswith("{"):
            path = Path(source)
            if not path.is_file():
                raise ValueError(f"no such result file: {path}")
            text = path.read_text()
        data = json.loads(text)
        if data.get("schema") != SCHEMA:
            raise ValueError(f"expected schema {SCHEMA!r}, got {data.get('schema')!r}")
        return cls(data["config"], data["units"])

    def plot(self, path: str | Path, *, title: str | None = None) -> Path:
        """Save success bars with exact 95% CIs per task and policy (PNG)."""
        return plot_success_bars(self.summary(), path, title=title)

    @classmethod
    def concat(cls, results: Sequence[PairedResult]) -> PairedResult:
        """Join results of different tasks (same policies and reference) into one."""
        if not results:
            raise ValueError("concat needs at least one result")
        first = results[0]
        tasks: list[str] = []
        units: list[dict] = []
        for r in results:
            if r.policies != first.policies or r.reference != first.reference:
                raise ValueError(
                    f"cannot concat results over policies {r.policies} (reference "
                    f"{r.reference!r}) with {first.policies} (reference {first.reference!r})"
                )
            dup = set(tasks) & set(r.tasks)
            if dup:
                raise ValueError(f"task(s) {sorted(dup)} appear in more than one result")
            tasks += r.tasks
            units += r.units
        config = {**first.config, "tasks": tasks}
        return cls(config, units)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(tasks={self.tasks}, policies={self.policies}, "
            f"reference={self.reference!r}, units={len(self.units)})"
        )


# ----------------------------------------------------------------------------- helpers


def _atomic_write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def policy_fingerprint(policy: Any) -> str:
    """SHA-256 of a policy's class and ``state_dict`` (names, dtypes, shapes, values).

    Stored in the evaluation config so that resuming with different weights
    under the same name is refused rather than silently mixed.

    Examples:
        >>> a, b = torch.nn.Linear(2, 2), torch.nn.Linear(2, 2)
        >>> policy_fingerprint(a) == policy_fingerprint(a), policy_fingerprint(a) == policy_fingerprint(b)
        (True, False)
    """
    h = hashlib.sha256(f"{type(policy).__module__}.{type(policy).__qualname__}".encode())
    if isinstance(policy, torch.nn.Module):
        for name, t in sorted(policy.state_dict().items()):
            t = t.detach().cpu().contiguous()
            h.update(f"{name}:{t.dtype}:{tuple(t.shape)}".encode())
            h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def _obs_fingerprint(td: TensorDictBase, keys: Sequence[NestedKey]) -> str:
    h = hashlib.sha256()
    for key in keys:
        t = td.get(key).detach().cpu().contiguous()
        h.update(f"{key}:{t.dtype}:{tuple(t.shape)}".encode())
        h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def _observation_keys(env: Any, td: TensorDictBase) -> list[NestedKey]:
    spec = getattr(env, "observation_spec", None)
    keys = list(spec.keys(True, True)) if spec is not None else []
    # Labels ("scene_seed") and episode flags ("info") say nothing about the state.
    keys = [
        k
        for k in keys
        if k in td.keys(True, True) and _as_tuple(k)[0] not in ("scene_seed", "info")
    ]
    if not keys:
        keys = [k for k in ("observation", "pixels", "proprio", "task_cond") if k in td.keys()]
    if not keys:
        raise KeyError(
            f"reset TensorDict holds none of the observation keys; it has {list(td.keys(True, True))}"
        )
    return sorted(keys, key=str)


def default_reset(env: Any, seed: int) -> TensorDictBase:
    """Reset ``env`` on scene ``seed`` through the reset TensorDict's ``"scene_seed"``."""
    bs = env.batch_size
    td = TensorDict(
        {"scene_seed": torch.full(tuple(bs), int(seed), dtype=torch.int64)},
        batch_size=bs,
        device=getattr(env, "device", None),
    )
    return env.reset(td)


def _task_name(env: Any) -> str:
    for obj in (env, getattr(env, "base_env", None)):
        if obj is None:
            continue
        for attr in ("task", "env_id", "task_id"):
            v = getattr(obj, attr, None)
            if isinstance(v, str):
                return v
    return type(env).__name__


def _scalar(td: TensorDictBase, key: NestedKey) -> torch.Tensor | None:
    v = td.get(key, None)
    return None if v is None else v.detach().reshape(-1)


def _noise_role(noise_role: str | None, key: NestedKey) -> str:
    # Same convention as ``LockedNoiseBank.batch``: the key's last element names the
    # stream, so video and action noise are independent draws for every chunk.
    stream = _as_tuple(key)[-1]
    return stream if noise_role is None else f"{noise_role}/{stream}"


def _draw_noise(bank: Any, *, seed: int, role: str, chunk: int, shape) -> Any:
    return bank.noise(seed=seed, role=role, chunk_index=chunk, shape=tuple(shape))


def _make_bank(task: str, bank: Any) -> tuple[Any, Any]:
    """``(label, bank object or None)``; ints become ``LockedNoiseBank(task, id)`` lazily."""
    if isinstance(bank, (int, str)):
        return bank, None
    label = getattr(bank, "bank_id", None)
    if label is None:
        raise TypeError(f"noise bank {bank!r} is neither an id nor has a bank_id attribute")
    return label, bank


# ----------------------------------------------------------------------------- evaluate


def _run_episode(
    env: Any,
    policy: Any,
    *,
    name: str,
    task: str,
    seed: int,
    reset_seed: int,
    bank_label: Any,
    bank: Any,
    noise_role: str | None,
    limit: int,
    reset_fn: Callable[[Any, int], TensorDictBase],
    success_key: NestedKey,
    progress_key: NestedKey,
    exploration_type: Any,
    on_step: Callable[..., Any] | None,
) -> dict[str, Any]:
    from torchrl.envs.utils import set_exploration_type, step_mdp

    t0 = time.perf_counter()
    td = reset_fn(env, reset_seed)
    if td.batch_size.numel() != 1:
        raise ValueError(
            f"paired_evaluate runs one scene per env; env batch_size is {tuple(td.batch_size)}"
        )
    first = _obs_fingerprint(td, _observation_keys(env, td))
    noise_shapes = dict(getattr(policy, "noise_shapes", None) or {})
    if noise_shapes and bank is None:
        from torchrl_wamopd.modules import LockedNoiseBank

        bank = LockedNoiseBank(task, bank_label)
    success = False
    progress = None
    ret = 0.0
    steps = 0
    while steps < limit:
        for key, shape in noise_shapes.items():
            role = _noise_role(noise_role, key)
            n = _draw_noise(bank, seed=seed, role=role, chunk=steps, shape=shape)
            n = torch.as_tensor(n).reshape(*td.batch_size, *shape)
            td.set(key, n if td.device is None else n.to(td.device))
        with torch.no_grad(), set_exploration_type(exploration_type):
            td = policy(td)
            td = env.step(td)
        steps += 1
        r = _scalar(td, ("next", "reward"))
        if r is not None:
            ret += float(r.sum())
        s = _scalar(td, ("next", *_as_tuple(success_key)))
        if s is None:
            raise KeyError(f"env step holds no success entry {('next', *_as_tuple(success_key))}")
        success = success or bool(s.any())
        p = _scalar(td, ("next", *_as_tuple(progress_key)))
        if p is not None:
            pv = float(p.float().mean())
            progress = None if math.isnan(pv) else pv
        if on_step is not None:
            on_step(task=task, seed=seed, bank=bank_label, policy=name, macro_step=steps - 1, td=td)
        d = _scalar(td, ("next", "done"))
        if d is not None and bool(d.any()):
            break
        td = step_mdp(td)
    return {
        "success": success,
        "progress": progress,
        "macro_steps": steps,
        "return": ret,
        "wall_s": round(time.perf_counter() - t0, 4),
        "first_obs_sha256": first,
    }


def _as_tuple(key: NestedKey) -> tuple:
    return (key,) if isinstance(key, str) else tuple(key)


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

    Returns:
        The :class:`PairedResult`.

    Examples:
        >>> from torchrl_wamopd.envs import ManiSkillEnv  # doctest: +SKIP
        >>> res = paired_evaluate({"released": pi0, "opd": pi1},
        ...                       lambda: ManiSkillEnv("PickCube-v1", action_chunk=8),
        ...                       seeds=range(6), noise_banks=[0, 1])  # doctest: +SKIP
        >>> print(res.to_markdown())  # doctest: +SKIP
    """
    from torchrl.envs.utils import ExplorationType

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
            env_cache["?"] = env_fn()
            task = _task_name(env_cache["?"])
            env_cache[task] = env_cache.pop("?")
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
        "success_key": list(_as_tuple(success_key)),
        "progress_key": list(_as_tuple(progress_key)),
        "bootstrap": {
            "seed": int(bootstrap_seed),
            "num_resamples": int(bootstrap_resamples),
            "cluster": bootstrap_cluster,
            "confidence": 0.95,
        },
    }

    done_units: dict[tuple, dict] = {}
    if out_path is not None and Path(out_path).is_file():
        old = PairedResult.from_json(Path(out_path))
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
            done_units[(u["task"], u["seed"], str(u["bank"]))] = u

    plan = [(t, s, b) for t in tasks for s in seeds for b in bank_labels]
    units: list[dict] = []
    bar = None
    if progress_bar:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(plan), desc="paired eval", unit="unit")
    try:
        for t, s, b in plan:
            key = (t, s, str(b))
            if key in done_units:
                units.append(done_units[key])
                if bar is not None:
                    bar.update(1)
                continue
            if t not in env_cache:
                env_cache[t] = factories[t]()
            env = env_cache[t]
            limit = max_macro_steps if max_macro_steps is not None else 100_000
            outcomes = {}
            for n in names:
                rs = s if seed_fn is None else int(seed_fn(n, s))
                outcomes[n] = _run_episode(
                    env,
                    policies[n],
                    name=n,
                    task=t,
                    seed=s,
                    reset_seed=rs,
                    bank_label=b,
                    bank=bank_objs[b],
                    noise_role=noise_role,
                    limit=limit,
                    reset_fn=reset_fn,
                    success_key=success_key,
                    progress_key=progress_key,
                    exploration_type=exploration_type,
                    on_step=on_step,
                )
                if max_macro_steps is None and outcomes[n]["macro_steps"] >= limit:
                    raise ValueError(
                        f"policy {n!r} ran {limit} macro-steps on seed {s} without done; "
                        "set max_macro_steps or a max_episode_steps on the env"
                    )
            ref_hash = outcomes[names[0]]["first_obs_sha256"]
            bad = [n for n in names if outcomes[n]["first_obs_sha256"] != ref_hash]
            if bad:
                raise ValueError(
                    f"initial states differ on unit (task={t!r}, seed={s}, bank={b!r}): first "
                    f"observation of {bad} differs from {names[0]!r}; pairing is broken"
                )
            units.append({"task": t, "seed": s, "bank": b, "outcomes": outcomes})
            if out_path is not None:
                PairedResult(config, units + _later_done(plan, units, done_units)).to_json(out_path)
            if bar is not None:
                bar.update(1)
                bar.set_postfix({n: sum(u["outcomes"][n]["success"] for u in units) for n in names})
    finally:
        if bar is not None:
            bar.close()
        for e in env_cache.values() if close_envs else ():
            close = getattr(e, "close", None)
            if close is not None:
                try:
                    close()
                except Exception:  # noqa: BLE001 -- closing is best effort
                    pass
    result = PairedResult(config, units)
    if out_path is not None:
        result.to_json(out_path)
    return result


def _later_done(plan, units, done_units) -> list[dict]:
    """Finished units from a resumed file not yet re-listed (kept when writing mid-run)."""
    have = {(u["task"], u["seed"], str(u["bank"])) for u in units}
    return [
        done_units[(t, s, str(b))]
        for t, s, b in plan
        if (t, s, str(b)) in done_units and (t, s, str(b)) not in have
    ]
