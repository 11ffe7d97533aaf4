"""What a paired evaluation runs, and where: :class:`PairedSpec`.

The spec groups everything that decides the units and how they run (env factory,
task, scene seeds, noise banks, episode cap, noise role and temperatures, backend and
workers, outcome cache, progress bar, bootstrap settings), so
:func:`~torchrl_wamopd.evaluation.paired_evaluate` takes the policies, one spec and a
few per-call options. A spec is frozen and checked when built: a bad field fails
before any env is made, with an error naming it.
"""

from __future__ import annotations

import numbers
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import KW_ONLY, dataclass
from typing import Any

from tensordict.utils import NestedKey

from torchrl_wamopd.evaluation.workers import _START_METHODS, BACKENDS
from torchrl_wamopd.utils.checks import (
    check_bool,
    check_choice,
    check_float,
    check_int,
    check_seed,
)

__all__ = ["PairedSpec"]


@dataclass(frozen=True)
class PairedSpec:
    """The units of a paired evaluation and how they run.

    Args:
        env_fn: a factory returning a TorchRL env (``batch_size`` with one element), or
            ``task -> factory`` to evaluate several tasks (kept separate in the result).

    Keyword Args:
        seeds: held-out scene seeds (distinct; stored as a tuple of ints).
        noise_banks: bank ids (``LockedNoiseBank(task, id)`` is built when a policy
            needs noise) or bank objects with a ``bank_id``.
        task: task name for a single factory (default: read from the env). Needed with
            ``cache`` (the cache is per task).
        max_macro_steps: cap on policy calls per episode (``None``: until done).
        noise_role: prefix of the noise-bank role shared by all policies. The role is
            the noise key's last element (``"video"``, ``"action"``, as in
            ``LockedNoiseBank.batch``), or ``f"{noise_role}/{stream}"``.
        noise_scales: ``policy name -> sampler temperature`` (a float ``>= 0``) for the
            policies given as bare World Action Models: each runs as
            ``WAMPolicy(model, noise_scale=...)``; a bare model not named runs at ``1.0``.
            A policy given as anything else must not be named.
        backend: where units run: ``"serial"`` (this process), ``"process"``
            (``num_workers`` worker processes, see
            :mod:`~torchrl_wamopd.evaluation.workers`) or ``"ray"`` (``num_workers`` Ray
            actors on the running cluster, else on a local one started for the call by
            :func:`~torchrl_wamopd.utils.ray_utils.init_ray`; needs
            ``pip install -e ".[ray]"``). Per-unit outcomes do not depend on it: a unit's
            outcomes depend only on its scene seed and locked noise. Parallel backends
            ship the policies, ``env_fn``, ``reset_fn`` and ``seed_fn`` to the workers
            with cloudpickle (closures work), run torch on one thread per worker and do
            not take an ``on_step`` hook (its side effects would stay in the workers).
        num_workers: worker processes / actors of a parallel backend (``1`` with
            ``"serial"``).
        start_method: ``"forkserver"`` or ``"spawn"`` for ``backend="process"``
            (``fork`` hangs with SAPIEN). Scripts must guard their entry point with
            ``if __name__ == "__main__":``.
        fresh_scene: rebuild a ManiSkill env's physics scene before every episode
            (``reset(options={"reconfigure": True})``, about 0.9 s). ManiSkill's CPU
            simulation otherwise carries state across seeded resets, so an episode would
            depend on the episodes the env ran before it: the policies of a unit would
            not be exactly paired, and serial and parallel runs would differ. ``False``
            is the faster, history-dependent behaviour of results files that record no
            ``fresh_scene`` (they read as ``False``). Envs that wrap no ManiSkill env are
            simply reset.
        randomize: a :class:`~torchrl_wamopd.envs.randomize.RandomizeSpec`: every env
            the units run in is randomised by it
            (:func:`~torchrl_wamopd.envs.randomize.randomize_env`), each scene from its
            scene seed and the spec's seed alone, so all policies of a unit see the same
            randomised scene. Stated in the result's config and part of the outcome
            cache's keys. ``None``: the tasks' own scenes.
        num_threads: torch intra-op threads while units run (restored afterwards; every
            worker uses it too). The thread count changes the order of float
            reductions, hence trajectories: ``1`` (default) makes the serial run equal to
            the workers' bit for bit. ``None`` leaves torch's setting as it is (the
            behaviour of results files that record no ``num_threads``; workers then use
            1).
        cache: an :class:`~torchrl_wamopd.evaluation.cache.OutcomeCache`: the policies
            the call names ``cached`` take their per-unit outcomes from it where it has
            them, and store the ones they run (``None``: every policy runs).
        progress_bar: show a tqdm bar over units.
        close_envs: close the envs built from ``env_fn`` at the end.
        reset_fn: ``(env, seed) -> reset TensorDict``; default puts ``"scene_seed"`` in
            the reset TensorDict.
        seed_fn: ``(policy name, unit seed) -> seed actually reset on``. A test hook:
            perturbing one policy's seed must trip the equality check.
        success_key, progress_key: keys under ``"next"`` of the latched success flag and
            of the task progress (NaN or absent: recorded as ``None``).
        exploration_type: TorchRL exploration type during calls (default
            ``DETERMINISTIC``).
        bootstrap_seed, bootstrap_resamples, bootstrap_cluster: paired bootstrap
            settings (``cluster="seed"`` keeps the banks of a scene together; ``"unit"``
            treats units as independent).

    Raises:
        TypeError, ValueError: a field has the wrong type or value (the error names it).

    Examples:
        >>> from dataclasses import replace
        >>> spec = PairedSpec(lambda: None, task="PushCube-v1", seeds=range(1000000, 1000003),
        ...                   noise_banks=[0, 1], max_macro_steps=20)
        >>> spec.seeds, spec.noise_banks, spec.backend
        ((1000000, 1000001, 1000002), (0, 1), 'serial')
        >>> replace(spec, backend="process", num_workers=2).num_workers
        2
        >>> replace(spec, seeds=[])
        Traceback (most recent call last):
        ...
        ValueError: PairedSpec.seeds must be non-empty and distinct, got []
        >>> replace(spec, num_workers=-1)
        Traceback (most recent call last):
        ...
        ValueError: PairedSpec.num_workers must be >= 1, got -1
        >>> replace(spec, noise_scales={"released": "hot"})
        Traceback (most recent call last):
        ...
        TypeError: PairedSpec.noise_scales['released'] must be a number, got 'hot' (str)
    """

    env_fn: Callable[[], Any] | Mapping[str, Callable[[], Any]]
    _: KW_ONLY
    seeds: Sequence[int]
    noise_banks: Sequence[Any]
    task: str | None = None
    max_macro_steps: int | None = None
    noise_role: str | None = None
    noise_scales: Mapping[str, float] | None = None
    backend: str = "serial"
    num_workers: int = 1
    start_method: str = "forkserver"
    fresh_scene: bool = True
    randomize: Any = None
    num_threads: int | None = 1
    cache: Any = None
    progress_bar: bool = True
    close_envs: bool = True
    reset_fn: Callable[[Any, int], Any] | None = None
    seed_fn: Callable[[str, int], int] | None = None
    success_key: NestedKey = ("info", "success")
    progress_key: NestedKey = ("info", "progress")
    exploration_type: Any = None
    bootstrap_seed: int = 0
    bootstrap_resamples: int = 10_000
    bootstrap_cluster: str = "seed"

    def __post_init__(self) -> None:
        def put(name: str, value: Any) -> None:
            object.__setattr__(self, name, value)

        if isinstance(self.env_fn, Mapping):
            if not self.env_fn or not all(callable(f) for f in self.env_fn.values()):
                raise TypeError(
                    "PairedSpec.env_fn must be a callable or a non-empty mapping "
                    f"task -> callable, got {self.env_fn!r}"
                )
            if self.task is not None:
                raise ValueError("PairedSpec.task: pass task= only with a single env factory")
            put("env_fn", dict(self.env_fn))
        elif not callable(self.env_fn):
            raise TypeError(f"PairedSpec.env_fn must be callable, got {self.env_fn!r}")
        if self.task is not None and not isinstance(self.task, str):
            raise TypeError(f"PairedSpec.task must be a str or None, got {self.task!r}")
        put("seeds", _seeds(self.seeds))
        if isinstance(self.noise_banks, (str, bytes, Mapping)) or not isinstance(
            self.noise_banks, Iterable
        ):
            raise TypeError(f"PairedSpec.noise_banks must be a sequence, got {self.noise_banks!r}")
        put("noise_banks", tuple(self.noise_banks))
        for i, b in enumerate(self.noise_banks):
            if isinstance(b, numbers.Real) and not isinstance(b, numbers.Integral):
                raise TypeError(f"PairedSpec.noise_banks[{i}] must be an int bank id, got {b!r}")
        if not self.noise_banks:
            raise ValueError("PairedSpec.noise_banks must be non-empty")
        if self.max_macro_steps is not None:
            put(
                "max_macro_steps",
                check_int(self.max_macro_steps, "PairedSpec.max_macro_steps", low=1),
            )
        if self.noise_role is not None and not isinstance(self.noise_role, str):
            raise TypeError(f"PairedSpec.noise_role must be a str or None, got {self.noise_role!r}")
        put("noise_scales", _noise_scales(self.noise_scales))
        check_choice(self.backend, "PairedSpec.backend", BACKENDS)
        if self.start_method == "fork":
            raise ValueError(
                "PairedSpec.start_method='fork' hangs with SAPIEN; use 'forkserver' or 'spawn'"
            )
        check_choice(self.start_method, "PairedSpec.start_method", _START_METHODS)
        put("num_workers", check_int(self.num_workers, "PairedSpec.num_workers", low=1))
        if self.backend == "serial" and self.num_workers != 1:
            raise ValueError(
                f"PairedSpec: backend='serial' runs in this process; num_workers="
                f"{self.num_workers} needs backend='process' (or 'ray')"
            )
        check_bool(self.fresh_scene, "PairedSpec.fresh_scene")
        if self.randomize is not None:
            from torchrl_wamopd.envs.randomize import RandomizeSpec

            if not isinstance(self.randomize, RandomizeSpec):
                raise TypeError(
                    f"PairedSpec.randomize must be a RandomizeSpec or None, got {self.randomize!r}"
                )
        if self.num_threads is not None:
            put("num_threads", check_int(self.num_threads, "PairedSpec.num_threads", low=1))
        if self.cache is not None:
            if not all(hasattr(self.cache, a) for a in ("get", "put", "unit_key")):
                raise TypeError(f"PairedSpec.cache must be an OutcomeCache, got {self.cache!r}")
            if self.task is None:
                raise ValueError("PairedSpec.cache needs PairedSpec.task (the cache is per task)")
        check_bool(self.progress_bar, "PairedSpec.progress_bar")
        check_bool(self.close_envs, "PairedSpec.close_envs")
        for name in ("reset_fn", "seed_fn"):
            fn = getattr(self, name)
            if fn is not None and not callable(fn):
                raise TypeError(f"PairedSpec.{name} must be callable or None, got {fn!r}")
        put("bootstrap_seed", check_int(self.bootstrap_seed, "PairedSpec.bootstrap_seed"))
        put(
            "bootstrap_resamples",
            check_int(self.bootstrap_resamples, "PairedSpec.bootstrap_resamples", low=1),
        )
        check_choice(self.bootstrap_cluster, "PairedSpec.bootstrap_cluster", ("seed", "unit"))

    def policies(self, policies: Mapping[str, Any]) -> dict[str, Any]:
        """``policies`` as run: bare World Action Models wrapped at their ``noise_scales``.

        Raises:
            ValueError: ``noise_scales`` names a policy that is not given, or one given
                as something else than a bare model (a ``WAMPolicy`` has its own scale).

        Examples:
            >>> import torch
            >>> spec = PairedSpec(lambda: None, seeds=[0], noise_banks=[0])
            >>> list(spec.policies({"linear": torch.nn.Linear(2, 2)}))
            ['linear']
        """
        scales = self.noise_scales or {}
        unknown = [n for n in scales if n not in policies]
        if unknown:
            raise ValueError(
                f"PairedSpec.noise_scales names {unknown}, not among the policies {list(policies)}"
            )
        from torchrl_wamopd.modules import WAMPolicy, WorldActionModel

        out = {}
        for name, policy in policies.items():
            if isinstance(policy, WorldActionModel):
                policy = WAMPolicy(policy, noise_scale=scales.get(name, 1.0))
            elif name in scales:
                raise ValueError(
                    f"PairedSpec.noise_scales[{name!r}]: policy {name!r} is a "
                    f"{type(policy).__name__}, not a bare WorldActionModel; give it its scale "
                    "itself (WAMPolicy(model, noise_scale=...))"
                )
            out[name] = policy
        return out


def _seeds(seeds: Any) -> tuple[int, ...]:
    if isinstance(seeds, (str, bytes, Mapping)) or not isinstance(seeds, Iterable):
        raise TypeError(f"PairedSpec.seeds must be a sequence of ints, got {seeds!r}")
    seeds = list(seeds)
    bad = [s for s in seeds if isinstance(s, bool) or not isinstance(s, numbers.Integral)]
    if bad:
        raise TypeError(f"PairedSpec.seeds must be ints, got {bad}")
    out = tuple(check_seed(s, f"PairedSpec.seeds[{i}]") for i, s in enumerate(seeds))
    if not out or len(set(out)) != len(out):
        raise ValueError(f"PairedSpec.seeds must be non-empty and distinct, got {list(out)}")
    return out


def _noise_scales(scales: Any) -> dict[str, float] | None:
    if scales is None:
        return None
    if not isinstance(scales, Mapping):
        raise TypeError(
            "PairedSpec.noise_scales must be a mapping policy name -> float or None, got "
            f"{scales!r} ({type(scales).__name__})"
        )
    return {
        str(n): check_float(s, f"PairedSpec.noise_scales[{n!r}]", low=0.0)
        for n, s in scales.items()
    }
