"""Running evaluation units: one ``(task, scene seed, noise bank)`` for every policy.

:class:`UnitRunner` is what every backend of
:func:`~torchrl_wamopd.evaluation.paired_evaluate` calls, in the caller's process
(``backend="serial"``) or in a worker (``"process"``, ``"ray"``): it holds the
policies and the env factories, builds one env per task lazily, and runs each policy
of a unit from the unit's scene seed on the bank's locked noise, checking that the
first observations of all policies hash equal. With ``fresh_scene`` (the evaluator's
default) a ManiSkill scene is rebuilt before every episode, so a unit's outcomes depend
only on the unit, never on which episodes ran before it in that process: that is what
makes policies exactly paired and lets units be sharded over workers.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey

from torchrl_wamopd.utils.keys import encode_parts

__all__ = ["UnitRunner", "default_reset", "policy_fingerprint", "rebuild_scene", "success_now"]

_OUTCOME_FIELDS = (
    "success",
    "success_once",
    "success_at_end",
    "progress",
    "macro_steps",
    "return",
    "wall_s",
    "first_obs_sha256",
)
_NO_LIMIT = 100_000


#: names the fingerprint's encoding: one of another encoding never equals one of this
_FINGERPRINT_FORMAT = "policy_fingerprint/2"


def policy_fingerprint(policy: Any) -> str:
    """SHA-256 of a policy's class and ``state_dict`` (names, dtypes, shapes, values).

    Stored in the evaluation config so that resuming with different weights
    under the same name is refused rather than silently mixed. A policy whose actions
    also depend on settings outside its weights names them in a ``fingerprint_extras()``
    dict (e.g. :class:`~torchrl_wamopd.modules.WAMPolicy`'s ``noise_scale``); an empty
    dict adds nothing, so such a policy at its defaults keeps its weights' fingerprint.

    Examples:
        >>> a, b = torch.nn.Linear(2, 2), torch.nn.Linear(2, 2)
        >>> policy_fingerprint(a) == policy_fingerprint(a), policy_fingerprint(a) == policy_fingerprint(b)
        (True, False)
    """
    # every part length-prefixed (encode_parts): class "m.A" with a key "bc.w" and class
    # "m.Ab" with "c.w", or a key holding ":", never hash alike
    h = hashlib.sha256(encode_parts(_FINGERPRINT_FORMAT, type(policy).__module__,
                                    type(policy).__qualname__))  # fmt: skip
    if isinstance(policy, torch.nn.Module):
        for name, t in sorted(policy.state_dict().items()):
            t = t.detach().cpu().contiguous()
            raw = t.view(torch.uint8).numpy().tobytes() if t.numel() else b""
            h.update(encode_parts(str(name), str(t.dtype), *map(int, t.shape), b"|", raw))
    extras = getattr(policy, "fingerprint_extras", None)
    extras = extras() if callable(extras) else None
    if extras:
        h.update(encode_parts("extras", json.dumps(extras, sort_keys=True)))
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


def _maniskill_env(env: Any) -> Any | None:
    """The ManiSkill ``BaseEnv`` under a TorchRL env (``TransformedEnv`` layers included)."""
    from torchrl_wamopd.envs.compat import maniskill_base

    return maniskill_base(env)


def rebuild_scene(env: Any, seed: int) -> bool:
    """Rebuild a ManiSkill env's physics scene on ``seed``; ``False`` if ``env`` has none.

    ManiSkill's CPU simulation carries state from one episode to the next that its
    seeded reset does not clear: the same scene seed, the same first observation and
    the same actions give a (slightly) different trajectory depending on what the env
    ran before (measured: PushCube-v1, released student, 8 macro-steps, return 12.8777
    in a fresh env vs 12.8804 after one earlier episode). A reset with
    ``options={"reconfigure": True}`` deletes and rebuilds the scene, after which the
    episode is that of a fresh env, whatever ran before (about 0.9 s here).

    Examples:
        >>> rebuild_scene(object(), 0)  # not a ManiSkill env: nothing to rebuild
        False
    """
    inner = _maniskill_env(env)
    if inner is None:
        return False
    inner.reset(seed=int(seed), options={"reconfigure": True})
    return True


def success_now(env: Any) -> bool | None:
    """ManiSkill's success predicate on the env's current state (``None``: not ManiSkill).

    The env's ``("info", "success")`` is latched over an episode; ManiSkill's
    ``success_at_end`` is the predicate itself at the episode's last step, which is
    ``evaluate()`` on the final state (a read: the simulation does not move).

    Examples:
        >>> success_now(object()) is None
        True
    """
    inner = _maniskill_env(env)
    if inner is None or not hasattr(inner, "evaluate"):
        return None
    info = inner.evaluate()
    s = info.get("success") if isinstance(info, dict) else None
    return None if s is None else bool(torch.as_tensor(s).reshape(-1)[0])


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
    fresh_scene: bool = False,
) -> dict[str, Any]:
    from torchrl.envs.utils import set_exploration_type, step_mdp

    t0 = time.perf_counter()
    if fresh_scene:
        rebuild_scene(env, reset_seed)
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
    at_end = False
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
        at_end = bool(s.any())
        success = success or at_end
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
    # ManiSkill's metrics: success at any step (the latch, ORed over every control step)
    # and at the last step (the predicate on the final state; the last step's flag for an
    # env that is not ManiSkill's, exact when that flag is not latched).
    now = success_now(env)
    return {
        "success": success,
        "success_once": success,
        "success_at_end": at_end if now is None else now,
        "progress": progress,
        "macro_steps": steps,
        "return": ret,
        "wall_s": round(time.perf_counter() - t0, 4),
        "first_obs_sha256": first,
    }


def _as_tuple(key: NestedKey) -> tuple:
    return (key,) if isinstance(key, str) else tuple(key)


class UnitRunner:
    """Runs evaluation units; one per :meth:`run` call, every policy, pairing checked.

    Args:
        policies: ``name -> policy``, run in this order.
        factories: ``task -> env factory``.

    Keyword Args:
        banks: ``bank label -> bank object`` (``None``: ``LockedNoiseBank(task, label)``).
        max_macro_steps: cap on policy calls per episode (``None``: until done; an
            episode that then runs ``100000`` calls raises).
        noise_role, reset_fn, seed_fn, success_key, progress_key, exploration_type,
            on_step: as in :func:`~torchrl_wamopd.evaluation.paired_evaluate`.
        envs: envs already built, ``task -> env`` (reused, e.g. the one the task name was
            read from).
        fresh_scene: rebuild a ManiSkill env's scene before every episode
            (:func:`rebuild_scene`), so that an episode depends only on its unit, not on
            the episodes the env ran before.
        randomize: a :class:`~torchrl_wamopd.envs.randomize.RandomizeSpec` every env is
            randomised by when first used (``None``: none).

    Examples:
        >>> runner = UnitRunner({}, {})
        >>> runner.close()
    """

    def __init__(
        self,
        policies: Mapping[str, Any],
        factories: Mapping[str, Callable[[], Any]],
        *,
        banks: Mapping[Any, Any] | None = None,
        max_macro_steps: int | None = None,
        noise_role: str | None = None,
        reset_fn: Callable[[Any, int], TensorDictBase] | None = None,
        seed_fn: Callable[[str, int], int] | None = None,
        success_key: NestedKey = ("info", "success"),
        progress_key: NestedKey = ("info", "progress"),
        exploration_type: Any = None,
        on_step: Callable[..., Any] | None = None,
        envs: Mapping[str, Any] | None = None,
        fresh_scene: bool = False,
        randomize: Any = None,
    ):
        self.policies = dict(policies)
        self.factories = dict(factories)
        self.banks = dict(banks or {})
        self.max_macro_steps = max_macro_steps
        self.noise_role = noise_role
        self.reset_fn = default_reset if reset_fn is None else reset_fn
        self.seed_fn = seed_fn
        self.success_key, self.progress_key = success_key, progress_key
        if exploration_type is None:
            from torchrl.envs.utils import ExplorationType

            exploration_type = ExplorationType.DETERMINISTIC
        self.exploration_type = exploration_type
        self.on_step = on_step
        self.envs: dict[str, Any] = dict(envs or {})
        self.fresh_scene = bool(fresh_scene)
        self.randomize = randomize
        self._randomized: set[str] = set()

    def env(self, task: str) -> Any:
        """The env of ``task`` (built on first use; randomised by ``randomize``)."""
        if task not in self.envs:
            if task not in self.factories:
                raise KeyError(f"no env factory for task {task!r}; tasks: {list(self.factories)}")
            self.envs[task] = self.factories[task]()
        if self.randomize is not None and task not in self._randomized:
            from torchrl_wamopd.envs.randomize import randomize_env

            randomize_env(self.envs[task], self.randomize, task=task)
            self._randomized.add(task)
        return self.envs[task]

    def run(self, task: str, seed: int, bank: Any) -> dict[str, Any]:
        """One unit: ``{"task", "seed", "bank", "outcomes": {policy: outcome}}``."""
        env = self.env(task)
        limit = self.max_macro_steps if self.max_macro_steps is not None else _NO_LIMIT
        names = list(self.policies)
        outcomes = {}
        for n in names:
            rs = seed if self.seed_fn is None else int(self.seed_fn(n, seed))
            outcomes[n] = _run_episode(
                env,
                self.policies[n],
                name=n,
                task=task,
                seed=seed,
                reset_seed=rs,
                bank_label=bank,
                bank=self.banks.get(bank),
                noise_role=self.noise_role,
                limit=limit,
                reset_fn=self.reset_fn,
                success_key=self.success_key,
                progress_key=self.progress_key,
                exploration_type=self.exploration_type,
                on_step=self.on_step,
                fresh_scene=self.fresh_scene,
            )
            if self.max_macro_steps is None and outcomes[n]["macro_steps"] >= limit:
                raise ValueError(
                    f"policy {n!r} ran {limit} macro-steps on seed {seed} without done; "
                    "set max_macro_steps or a max_episode_steps on the env"
                )
        ref_hash = outcomes[names[0]]["first_obs_sha256"]
        bad = [n for n in names if outcomes[n]["first_obs_sha256"] != ref_hash]
        if bad:
            raise ValueError(
                f"initial states differ on unit (task={task!r}, seed={seed}, bank={bank!r}): "
                f"first observation of {bad} differs from {names[0]!r}; pairing is broken"
            )
        return {"task": task, "seed": seed, "bank": bank, "outcomes": outcomes}

    def close(self) -> None:
        """Close the envs this runner holds (best effort)."""
        for e in self.envs.values():
            close = getattr(e, "close", None)
            if close is not None:
                try:
                    close()
                except Exception:  # noqa: BLE001 -- closing is best effort
                    pass
        self.envs.clear()
