"""Reuse the per-unit outcomes of policies that do not change across evaluations.

A unit's outcome depends only on the policy's weights, the unit (task, scene seed,
noise bank) and the evaluation settings (episode cap, noise role, fresh scene, thread
count, scene randomisation) on one machine: the teacher and the released student of a task give the same
160 outcomes in every comparison of OPD variants. :class:`OutcomeCache` stores them
per ``(task, policy fingerprint)``; :func:`~torchrl_wamopd.evaluation.paired_evaluate`
with ``PairedSpec(cache=...)`` runs only the policies (and units) it lacks and merges
the rest into one :class:`~torchrl_wamopd.evaluation.result.PairedResult`.

A cached outcome is used only where its key matches exactly, and, whenever another
policy runs on the same unit, only if its first-observation hash equals that run's:
a cache filled from another env (codec, camera, task version) is refused, naming the
unit. Float kernels differ between machines, so keep one cache per machine.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from torchrl_wamopd.evaluation.paired import _evaluate
from torchrl_wamopd.evaluation.result import PairedResult
from torchrl_wamopd.evaluation.runner import policy_fingerprint
from torchrl_wamopd.evaluation.spec import PairedSpec
from torchrl_wamopd.utils.io import atomic_write_json, read_json
from torchrl_wamopd.utils.keys import path_component

__all__ = ["OutcomeCache"]

#: ``PairedSpec`` fields a unit's outcome depends on (with their defaults).
_SETTINGS = {"max_macro_steps": None, "noise_role": None, "fresh_scene": True, "num_threads": 1}


class OutcomeCache:
    """Per-unit outcomes keyed by task, policy fingerprint, unit and settings.

    One JSON file per ``(task, fingerprint)`` under ``root``, replaced atomically.

    Args:
        root: the cache folder (created on first write).

    Keyword Args:
        env_key: names the env the outcomes come from (a non-empty str, e.g. the release
            folder); part of every key, so two envs of one task never share outcomes.

    Examples:
        >>> import tempfile
        >>> cache = OutcomeCache(tempfile.mkdtemp(), env_key="packaged")
        >>> key = cache.unit_key(1000000, 0, {"max_macro_steps": 20})
        >>> cache.put("PushCube-v1", "abc", {key: {"success": True}})
        >>> cache.get("PushCube-v1", "abc", key)
        {'success': True}
        >>> cache.get("PushCube-v1", "abc", cache.unit_key(1000001, 0, {})) is None
        True
    """

    def __init__(self, root: str | Path, *, env_key: str = "default"):
        if not isinstance(env_key, str) or not env_key:
            raise TypeError(f"OutcomeCache env_key must be a non-empty str, got {env_key!r}")
        self.root = Path(root)
        self.env_key = env_key
        self._loaded: dict[tuple[str, str], dict] = {}

    @classmethod
    def for_codec(cls, root: str | Path, codec) -> OutcomeCache:
        """The cache of a release's WAM env, keyed by its codec's weights.

        ``wamopd eval --cache``, ``wamopd compare --cache`` and the protocol scripts all
        open it this way, so they share the teacher's and the released student's
        outcomes.

        Examples:
            >>> import tempfile, torch
            >>> OutcomeCache.for_codec(tempfile.mkdtemp(), torch.nn.Linear(2, 2)).env_key[:6]
            'codec:'
        """
        return cls(root, env_key=f"codec:{policy_fingerprint(codec)}")

    def unit_key(self, seed: int, bank: Any, settings: Mapping[str, Any]) -> str:
        """The key of one unit under ``settings`` (missing ones take their defaults).

        A ``"randomize"`` setting (a ``RandomizeSpec`` or its ``to_dict()``) enters the
        key, so a randomised unit never takes an unrandomised outcome (nor one of another
        spec); without it the key is the one of caches written before it existed.

        Examples:
            >>> from torchrl_wamopd.envs.randomize import RandomizeSpec
            >>> cache = OutcomeCache("/tmp/unused")
            >>> plain = cache.unit_key(7, 0, {})
            >>> plain == cache.unit_key(7, 0, {"randomize": None})
            True
            >>> plain == cache.unit_key(7, 0, {"randomize": RandomizeSpec(camera_pos=0.02)})
            False
        """
        s = {k: settings.get(k, v) for k, v in _SETTINGS.items()}
        randomize = _randomize_dict(settings.get("randomize"))
        if randomize is not None:
            s["randomize"] = randomize
        return json.dumps([int(seed), str(bank), s, self.env_key], sort_keys=True)

    def _file(self, task: str, fingerprint: str) -> Path:
        # plain task ids and hex fingerprints keep their paths; other names (a "/", "..")
        # become hashes, so ("a/b", "c") and ("a", "b/c") never share a file
        return self.root / path_component(task) / f"{path_component(fingerprint)}.json"

    def _entries(self, task: str, fingerprint: str) -> dict:
        k = (task, fingerprint)
        if k not in self._loaded:
            f = self._file(task, fingerprint)
            data = read_json(f, what="outcome cache") if f.is_file() else {}
            if not isinstance(data, dict):
                raise ValueError(f"outcome cache {f} must hold a JSON object")
            self._loaded[k] = data
        return self._loaded[k]

    def get(self, task: str, fingerprint: str, key: str) -> dict | None:
        """The stored outcome, or ``None``."""
        return self._entries(task, fingerprint).get(key)

    def put(self, task: str, fingerprint: str, outcomes: Mapping[str, dict]) -> None:
        """Store ``key -> outcome`` entries (merged with what is there)."""
        entries = self._entries(task, fingerprint)
        entries.update({k: dict(v) for k, v in outcomes.items()})
        atomic_write_json(self._file(task, fingerprint), entries)

    def add_result(self, result: PairedResult, policies: Sequence[str]) -> int:
        """Store the outcomes of ``policies`` from an earlier ``PairedResult`` (e.g. a file).

        Its config must name the policies' fingerprints and the settings it ran with
        (every ``paired_evaluate`` file does); returns the number of outcomes stored.

        Examples:
            >>> import tempfile
            >>> r = PairedResult({"reference": "r", "policy_fingerprints": {"r": "f0"},
            ...     "max_macro_steps": 4}, [{"task": "T", "seed": 5, "bank": 0,
            ...     "outcomes": {"r": {"success": True}}}])
            >>> cache = OutcomeCache(tempfile.mkdtemp())
            >>> cache.add_result(r, ["r"])
            1
            >>> cache.get("T", "f0", cache.unit_key(5, 0, {"max_macro_steps": 4}))
            {'success': True}
        """
        prints = result.config.get("policy_fingerprints") or {}
        missing = [p for p in policies if p not in prints]
        if missing:
            raise KeyError(f"the result names no fingerprint for {missing}")
        settings = {k: result.config.get(k, v) for k, v in _SETTINGS.items()}
        settings["randomize"] = result.config.get("randomize")
        per: dict[tuple[str, str], dict] = {}
        for u in result.units:
            for p in policies:
                key = self.unit_key(u["seed"], u["bank"], settings)
                per.setdefault((u["task"], prints[p]), {})[key] = u["outcomes"][p]
        for (task, fp), outcomes in per.items():
            self.put(task, fp, outcomes)
        return sum(len(v) for v in per.values())


def _randomize_dict(value: Any) -> dict | None:
    """A randomisation setting as the dict a record states (``None``: none)."""
    if value is None or isinstance(value, Mapping):
        return None if value is None else dict(value)
    return value.to_dict()


def _with_cache(
    policies: Mapping[str, Any],
    spec: PairedSpec,
    *,
    cached: Sequence[str],
    reference: str | None,
    run_path: str | Path | None,
) -> PairedResult:
    """The outcome-cache path of :func:`~torchrl_wamopd.evaluation.paired_evaluate`.

    ``spec.cache`` gives the outcomes of the ``cached`` policies where it has them; the
    policies that run do so under ``spec`` (restricted to the scenes they lack when only
    cached policies run), resumably into ``run_path``.

    Raises:
        KeyError: a ``cached`` name is not a policy.
        ValueError: a cached outcome's first observation differs from the one the
            running policies saw on that unit.
    """
    cache, task = spec.cache, spec.task
    names = list(policies)
    missing = [c for c in cached if c not in policies]
    if missing:
        raise KeyError(f"cached policies {missing} are not among the policies {names}")
    reference = names[0] if reference is None else reference
    if reference not in policies:
        raise KeyError(f"reference {reference!r} is not among the policies {names}")
    seeds, banks = list(spec.seeds), list(spec.noise_banks)
    settings = {k: getattr(spec, k) for k in _SETTINGS}
    randomize = _randomize_dict(spec.randomize)
    prints = {n: policy_fingerprint(p) for n, p in policies.items()}
    keys = {(s, str(b)): cache.unit_key(s, b, {**settings, "randomize": randomize})
            for s in seeds for b in banks}  # fmt: skip
    hits = {
        n: {u: cache.get(task, prints[n], k) for u, k in keys.items()} for n in names if n in cached
    }
    from_cache = [n for n, h in hits.items() if all(v is not None for v in h.values())]
    to_run = [n for n in names if n not in from_cache]
    units: dict[tuple[int, str], dict] = {
        (s, str(b)): {"task": task, "seed": s, "bank": b, "outcomes": {}}
        for s in seeds
        for b in banks
    }
    run_seeds = seeds
    if to_run and all(n in cached for n in to_run):
        # only partly cached policies run: on the scenes where one of them lacks a unit
        lacking = {u[0] for n in to_run for u, v in hits[n].items() if v is None}
        run_seeds = [s for s in seeds if s in lacking]
    config: dict[str, Any] = {}
    if to_run:
        run = _evaluate(
            {n: policies[n] for n in to_run},
            replace(spec, seeds=run_seeds, cache=None),
            reference=reference if reference in to_run else to_run[0],
            out_path=run_path,
            on_step=None,
            policy_ids=None,
        )
        config = dict(run.config)
        ran = {(int(u["seed"]), str(u["bank"])) for u in run.units}
        for u in run.units:
            units[(int(u["seed"]), str(u["bank"]))]["outcomes"].update(u["outcomes"])
        for n in to_run:
            if n in cached:
                cache.put(task, prints[n], {keys[u]: units[u]["outcomes"][n] for u in ran})
    for n in hits:
        for u, outcome in hits[n].items():
            if n in units[u]["outcomes"]:
                continue  # it ran on this unit
            ran = [o.get("first_obs_sha256") for o in units[u]["outcomes"].values()]
            mine = outcome.get("first_obs_sha256")
            if ran and mine is not None and ran[0] is not None and mine != ran[0]:
                raise ValueError(
                    f"cached outcome of {n!r} on unit (task {task}, seed {u[0]}, bank {u[1]}) "
                    f"started from another first observation than this run's ({mine[:12]} vs "
                    f"{ran[0][:12]}): the cache {cache.root} was filled from another env; "
                    "clear it or use another env_key"
                )
            units[u]["outcomes"][n] = outcome
    config.update(
        {
            "tasks": [task],
            "policies": names,
            "reference": reference,
            "seeds": seeds,
            "banks": config.get("banks", [str(b) for b in banks]),
            "policy_fingerprints": prints,
            "cached": from_cache,
            **settings,
            **({} if randomize is None else {"randomize": randomize}),
        }
    )
    ordered = [{**units[u], "outcomes": {n: units[u]["outcomes"][n] for n in names}} for u in keys]
    return PairedResult(config, ordered)
