"""TeacherLabelerPool: the teacher's labelling on N Ray actors, each holding a replica.

The many-step teacher solve is the most expensive call of the OPD loop.
:class:`TeacherLabelerPool` is a :class:`~torchrl_wamopd.transforms.TeacherLabeler` (the
same Transform, the same keys, the same checks) whose teacher calls run on a pool of Ray
actors through Ray's own :class:`ray.util.ActorPool`:

* the contexts are cut into the parts the local labeller would cut (``batch_size``
  contexts each, in order), each part is one actor call, and the results come back in
  the order asked (``ActorPool.map``), so the labels are **bit-identical** to the local
  labeller's at the same torch thread count: a label is a function of its part's entries
  and the locked (or stored) noise they name, never of the actor that solved it;
* a dead actor (killed, out of memory) is **restarted by Ray** with the same replica and
  its unfinished calls are retried (``max_restarts`` / ``max_task_retries``); past that
  budget the call raises :class:`LabelWorkerError` naming the actor, its pid and the
  contexts it was labelling. Every part is labelled exactly once into its own slot and
  the slots are counted: no label is dropped or duplicated silently.

Actors start at the first labelling call (a pool that is never used starts nothing) and
stop at :meth:`TeacherLabelerPool.close`; a later call starts them again. Without a
running Ray cluster the pool starts a local one
(:func:`~torchrl_wamopd.utils.ray_utils.init_ray`, one CPU per actor) and shuts it down
when it closes.
"""

from __future__ import annotations

import contextlib
import copy
import os
import re
from typing import Any

import torch
from tensordict import TensorDictBase

from torchrl_wamopd.modules import WorldActionModel
from torchrl_wamopd.transforms.teacher_labeler import TeacherLabeler
from torchrl_wamopd.utils.checks import check_int

__all__ = ["LabelWorkerError", "TeacherLabelerPool", "teacher_labeler"]


class LabelWorkerError(RuntimeError):
    """A labelling actor died past its restart budget; the message names it."""


def _label_actor_class(ray):
    """The Ray actor class of the pool (defined on first use: Ray is an optional extra)."""

    class _LabelActor:
        """One teacher replica: labels the parts it is handed with the local labeller's code."""

        def __init__(
            self, labeler: TeacherLabeler, device: str | None, num_threads: int, slot: int
        ):
            self.slot = slot
            os.environ["OMP_NUM_THREADS"] = str(num_threads)
            torch.set_num_threads(int(num_threads))
            if device is not None:
                labeler.teacher.to(device)
            self.labeler = labeler

        def pid(self) -> int:
            return os.getpid()

        def label(self, part: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor, int, int]:
            """``(z_T, a_T)`` of ``part`` and who solved it (slot, pid)."""
            dev = self.labeler.teacher.action_mean.device
            plan, chunk = self.labeler._label_part(part.to(dev))
            return plan.cpu(), chunk.cpu(), self.slot, os.getpid()

    return _LabelActor


class TeacherLabelerPool(TeacherLabeler):
    """A :class:`~torchrl_wamopd.transforms.TeacherLabeler` whose teacher calls run on Ray actors.

    Args:
        teacher: the frozen teacher; each actor holds a copy of it.

    Keyword Args:
        num_workers: Ray actors, each with one teacher replica.
        num_threads: torch threads per actor (labels are bit-identical to a local
            labeller running on as many threads).
        device: where the actors' replicas run (``None``: the teacher's device; a CUDA
            device gives each actor ``gpus_per_worker`` of a GPU).
        gpus_per_worker: GPUs each actor reserves when ``device`` is CUDA (default
            ``1 / num_workers``: all share one GPU).
        max_restarts: how many times Ray restarts a dead actor (each one) and retries its
            unfinished calls before the pool raises :class:`LabelWorkerError`.
        **kwargs: the :class:`~torchrl_wamopd.transforms.TeacherLabeler` keywords
            (``mode``, ``noise``, ``noise_bank``, ``batch_size``, keys, ...).

    Raises:
        ImportError: Ray is not installed (at the first labelling call).
        ValueError: the running Ray cluster has fewer CPUs than the actors need.
        LabelWorkerError: an actor died more than ``max_restarts`` times.

    Examples:
        >>> from torchrl_wamopd.models import WAMConfig
        >>> cfg = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=2, action_dim=3,
        ...                 latent_channels=2, latent_size=4, proprio_dim=4, task_cond_dim=3)
        >>> pool = TeacherLabelerPool(WorldActionModel(cfg, sampler="euler"), num_workers=2,
        ...                           batch_size=8)
        >>> pool.num_workers, pool.started  # no actor until the first call
        (2, False)
        >>> pool.close()  # stops the actors (none here)
    """

    def __init__(
        self,
        teacher: WorldActionModel,
        *,
        num_workers: int = 2,
        num_threads: int = 1,
        device: str | torch.device | None = None,
        gpus_per_worker: float | None = None,
        max_restarts: int = 1,
        **kwargs: Any,
    ):
        super().__init__(teacher, **kwargs)
        self.num_workers = check_int(num_workers, "TeacherLabelerPool num_workers", low=1)
        self.num_threads = check_int(num_threads, "TeacherLabelerPool num_threads", low=1)
        self.max_restarts = check_int(max_restarts, "TeacherLabelerPool max_restarts", low=0)
        self.device = None if device is None else str(torch.device(device))
        self.gpus_per_worker = gpus_per_worker
        self._kwargs = dict(kwargs)
        self._actors: list[Any] = []
        self._pids: list[int | None] = []
        self._pool = self._ref = None
        self._started_ray = False

    @property
    def started(self) -> bool:
        """Whether the actors are up."""
        return bool(self._actors)

    def worker_pids(self) -> list[int | None]:
        """The process id of each actor (as last seen; a restarted actor has a new one)."""
        return list(self._pids)

    # -- actors --------------------------------------------------------------------------
    def _device(self) -> str:
        return self.device or str(self.teacher.action_mean.device)

    def _replica(self) -> TeacherLabeler:
        """A plain local labeller with a CPU copy of the teacher: what each actor unpickles."""
        teacher = copy.deepcopy(self.teacher).to("cpu")
        kwargs = dict(self._kwargs)
        if self.noise == "independent":
            kwargs["noise_bank"] = self.noise_bank
        return TeacherLabeler(teacher, **kwargs)

    def start(self) -> None:
        """Start the actors (and a local Ray cluster when none runs); a no-op when up."""
        if self._actors:
            return
        from torchrl_wamopd.utils.ray_utils import cluster_cpus, init_ray, require_ray

        ray = require_ray("TeacherLabelerPool")
        from ray.util import ActorPool

        self._started_ray = init_ray(num_cpus=self.num_workers)
        try:
            if cluster_cpus() < self.num_workers:
                raise ValueError(
                    f"TeacherLabelerPool starts {self.num_workers} actors of one CPU each, but "
                    f"the running Ray cluster has {cluster_cpus():g} CPUs: lower num_workers"
                )
            device = self._device()
            gpus = 0.0
            if device.startswith("cuda"):
                gpus = self.gpus_per_worker or 1.0 / self.num_workers
            remote = ray.remote(
                num_cpus=1,
                num_gpus=gpus,
                max_restarts=self.max_restarts,
                max_task_retries=self.max_restarts,
            )(_label_actor_class(ray))
            # kept while the actors live: Ray restarts an actor from these arguments
            self._ref = ray.put(self._replica())
            self._actors = [
                remote.remote(self._ref, device, self.num_threads, i)
                for i in range(self.num_workers)
            ]
            self._pids = ray.get([a.pid.remote() for a in self._actors])
            self._pool = ActorPool(list(self._actors))
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Stop the actors (and the Ray cluster the pool started); a later call restarts them."""
        if self._actors:
            import ray

            for a in self._actors:
                with contextlib.suppress(Exception):
                    ray.kill(a, no_restart=True)
        self._actors, self._pids, self._pool, self._ref = [], [], None, None
        if self._started_ray:
            from torchrl_wamopd.utils.ray_utils import shutdown_ray

            shutdown_ray()
            self._started_ray = False

    def __enter__(self) -> TeacherLabelerPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        with contextlib.suppress(Exception):
            if self._actors:
                self.close()

    def __getstate__(self):  # actor handles and the pool stay in this process
        state = self.__dict__.copy()
        state.update(_actors=[], _pids=[], _pool=None, _ref=None, _started_ray=False)
        return state

    # -- labelling -----------------------------------------------------------------------
    def _label_parts(self, parts: list[TensorDictBase]) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Each part on an actor (``ActorPool.map``: results in the order asked)."""
        import ray

        self.start()
        keys = [k for k in (*self.in_keys, self.seed_key, self.index_key)
                if k in parts[0].keys(True)]  # fmt: skip
        payload = [part.select(*keys).cpu().clone() for part in parts]
        dev = self.teacher.action_mean.device
        out: list[tuple[torch.Tensor, torch.Tensor] | None] = [None] * len(parts)
        results = self._pool.map(lambda actor, part: actor.label.remote(part), payload)
        index = 0  # the part whose result is awaited
        try:
            for plan, chunk, slot, pid in results:
                self._pids[slot] = pid  # a restarted actor has a new process
                if out[index] is not None or plan.shape[0] != parts[index].shape[0]:
                    raise RuntimeError(
                        f"TeacherLabelerPool: part {index} came back twice or with "
                        f"{plan.shape[0]} labels for {parts[index].shape[0]} contexts"
                    )
                out[index] = (plan.to(dev), chunk.to(dev))
                index += 1
        except ray.exceptions.RayActorError as err:
            lo = index * self.batch_size
            raise LabelWorkerError(self._died(err, index, lo, lo + parts[index].shape[0])) from err
        except ray.exceptions.RayTaskError as err:
            cause = err.as_instanceof_cause()
            if hasattr(cause, "add_note"):
                cause.add_note(f"raised in a TeacherLabelerPool actor labelling part {index}")
            self.close()
            raise cause from None
        missing = [i for i, o in enumerate(out) if o is None]
        if missing:  # never expected: map yields one result per part
            raise RuntimeError(f"TeacherLabelerPool: parts {missing} came back without labels")
        return out

    def _died(self, err, index: int, lo: int, hi: int) -> str:
        """The error message naming the dead actor; closes the pool (the next call restarts)."""
        actor_id = getattr(err, "actor_id", None)
        ids = [a._actor_id.hex() for a in self._actors]
        slot = ids.index(actor_id) if actor_id in ids else None
        pid = self._pids[slot] if slot is not None else None
        cause = re.sub(r"\x1b\[[0-9;]*m", "", str(err)).strip().splitlines()
        name = f"actor {slot} (pid {pid}, id {actor_id})" if slot is not None else "an actor"
        self.close()
        return (
            f"TeacherLabelerPool: labelling {name} died past its {self.max_restarts} "
            f"restart(s) while labelling part {index} (contexts {lo}..{hi - 1}); no label of "
            f"this call was kept (the call labels all or nothing). Ray says: "
            f"{cause[0] if cause else type(err).__name__}"
        )

    def __repr__(self) -> str:
        return super().__repr__()[:-1] + f", num_workers={self.num_workers})"


def teacher_labeler(teacher: WorldActionModel, *, workers: int = 0, **kwargs) -> TeacherLabeler:
    """A local :class:`TeacherLabeler` (``workers=0``) or a :class:`TeacherLabelerPool` of ``workers``.

    Examples:
        >>> from torchrl_wamopd.models import WAMConfig
        >>> cfg = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=2, action_dim=3,
        ...                 latent_channels=2, latent_size=4, proprio_dim=4, task_cond_dim=3)
        >>> type(teacher_labeler(WorldActionModel(cfg, sampler="euler"))).__name__
        'TeacherLabeler'
    """
    if workers:
        return TeacherLabelerPool(teacher, num_workers=workers, **kwargs)
    return TeacherLabeler(teacher, **kwargs)
