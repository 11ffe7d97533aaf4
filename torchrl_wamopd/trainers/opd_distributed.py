"""Data-parallel OPD updates with ``torch.distributed``: :class:`~torchrl_wamopd.trainers.OPDTrainer`
under ``torchrun``.

Launched by ``torchrun --nproc-per-node N`` (which sets ``RANK``, ``WORLD_SIZE``,
``LOCAL_RANK`` and the rendezvous address), the trainer joins the process group
(``gloo`` for a CPU student, ``nccl`` for a CUDA one: the backend follows the device) and
splits the work so that N processes end with the adapters one process would have:

* **rank 0 collects and labels** (its labeller may be a
  :class:`~torchrl_wamopd.transforms.TeacherLabelerPool`) and broadcasts the labelled
  contexts; every rank holds the same replay buffer and draws the same permutation;
* **every rank steps**: each optimiser step's global minibatch is split into N
  contiguous shards; :class:`DistributedOPDStepper` runs the OPD loss on its shard inside
  :class:`~torch.nn.parallel.DistributedDataParallel` (over the loss module, whose only
  trainable parameters are the LoRA adapters), weighting each shard's mean by its share
  of the global batch's loss weights (padding and empty histories weigh 0), so DDP's
  gradient average is the gradient of the global minibatch's loss; clipping, the
  non-finite guard, AdamW and the adapter average then run identically on every rank;
* **rank 0 screens, logs, checkpoints and selects**; every rank resumes from the same
  checkpoint (a ``torchrun --max-restarts`` restart resumes by itself).

The single-process trainer is this with N = 1 and no process group.
"""

from __future__ import annotations

import atexit
import inspect
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase

from torchrl_wamopd.trainers.opd_stepper import OPDOptimizationStepper

__all__ = [
    "DistributedOPDStepper",
    "OPDDistributed",
    "backend_for",
    "launched_by_torchrun",
    "shard_bounds",
    "term_weights",
]

#: Loss entries reduced over the video plan's elements, and over the action chunk's.
VIDEO_TERMS = ("loss_video", "video_error")
ACTION_TERMS = ("loss_action", "loss_flow", "action_error", "action_error_env", "flow_error")


def launched_by_torchrun() -> bool:
    """Whether this process is one rank of a ``torchrun`` job (``RANK`` and ``WORLD_SIZE`` set).

    Examples:
        >>> import os
        >>> launched_by_torchrun() == ("RANK" in os.environ and "WORLD_SIZE" in os.environ)
        True
    """
    return "RANK" in os.environ and "WORLD_SIZE" in os.environ


def backend_for(device: torch.device | str) -> str:
    """The ``torch.distributed`` backend of a device: ``nccl`` on CUDA, ``gloo`` otherwise.

    Examples:
        >>> backend_for("cpu"), backend_for("cuda:1")
        ('gloo', 'nccl')
    """
    return "nccl" if torch.device(device).type == "cuda" else "gloo"


def shard_bounds(n: int, world_size: int, rank: int) -> tuple[int, int]:
    """Rows ``[lo, hi)`` of an ``n``-row minibatch that ``rank`` of ``world_size`` takes.

    Contiguous shards whose sizes differ by at most one (a shard may be empty).

    Examples:
        >>> [shard_bounds(7, 2, r) for r in range(2)]
        [(0, 3), (3, 7)]
        >>> shard_bounds(1, 2, 0)
        (0, 0)
    """
    return rank * n // world_size, (rank + 1) * n // world_size


def term_weights(loss_module, td: TensorDictBase) -> tuple[float, float]:
    """The weight sums that :class:`~torchrl_wamopd.objectives.OPDLoss` divides by, up to a
    constant per context: ``(video, action)``.

    The loss's means are ``sum(w x) / sum(w)`` with ``w`` the sample weight (0 for padding
    and empty histories) broadcast over the plan (video) and ``w`` times the real-action
    mask over the chunk (action and flow terms). A shard's share of the global sums is
    what its mean is weighted by in a data-parallel step.

    Examples:
        >>> import torch
        >>> from torchrl_wamopd.models import WAMConfig
        >>> from torchrl_wamopd.modules import WorldActionModel
        >>> from torchrl_wamopd.objectives import OPDLoss
        >>> cfg = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=2,
        ...                 action_dim=3, latent_channels=2, latent_size=4, proprio_dim=4)
        >>> loss = OPDLoss(WorldActionModel(cfg, sampler="consistency"))
        >>> mask = torch.tensor([[True, True], [False, False], [True, False]])
        >>> term_weights(loss, TensorDict({("history", "mask"): mask}, [3]))
        (2.0, 4.0)
    """
    from torchrl_wamopd.objectives._wam_loss import sample_weight

    keys = loss_module.tensor_keys
    td = td.reshape(-1)
    b = td.shape[0]
    dev = td.device if td.device is not None else torch.device("cpu")
    w = sample_weight(td, keys, b, dev).double()
    student = loss_module.student_network
    chunk = student.noise_shapes[student.keys.noise_action][0]
    amask = td.get(keys.action_mask, None)
    if amask is None:
        action = w.sum() * chunk
    else:
        am = amask.reshape(-1, chunk).to(device=w.device, dtype=w.dtype).expand(b, chunk)
        action = (w.view(b, 1) * am).sum()
    return float(w.sum()), float(action)


@dataclass
class OPDDistributed:
    """Where this process stands in a data-parallel OPD job (one process: rank 0 of 1).

    Attributes:
        rank: this process's rank.
        world_size: the number of processes.
        local_rank: its rank on this machine (its CUDA device with ``nccl``).
        enabled: a process group is in use (``torchrun``, even with one process).
        device: the student's device (the backend follows it).
        restart_count: ``torchrun``'s restart count (``> 0``: a restarted job, which resumes).

    Examples:
        >>> single = OPDDistributed()
        >>> single.is_main, single.on_main(lambda: 1), single.from_main(lambda: 2)
        (True, 1, 2)
    """

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    enabled: bool = False
    device: torch.device = torch.device("cpu")
    restart_count: int = 0
    started_group: bool = False

    @classmethod
    def from_env(cls, device: torch.device | str = "cpu") -> OPDDistributed:
        """Join (or find) the process group when launched by ``torchrun``; else one process.

        The group is initialised with :func:`backend_for` ``(device)`` from the ``env://``
        variables ``torchrun`` sets, and destroyed at exit when this call made it.
        """
        import torch.distributed as dist

        device = torch.device(device)
        if not (dist.is_available() and (dist.is_initialized() or launched_by_torchrun())):
            return cls(device=device)
        local_rank = int(os.environ.get("LOCAL_RANK", 0))
        started = False
        if not dist.is_initialized():
            if device.type == "cuda":
                torch.cuda.set_device(device if device.index is not None else local_rank)
            _init_group(backend_for(device))
            started = True
            atexit.register(_destroy_group)
        return cls(
            rank=dist.get_rank(),
            world_size=dist.get_world_size(),
            local_rank=local_rank,
            enabled=True,
            device=device,
            restart_count=int(os.environ.get("TORCHELASTIC_RESTART_COUNT", 0)),
            started_group=started,
        )

    @property
    def is_main(self) -> bool:
        """Rank 0: the process that collects, labels, screens, logs and checkpoints."""
        return self.rank == 0

    def on_main(self, fn: Callable[..., Any], *args, **kwargs) -> Any:
        """``fn(*args, **kwargs)`` on rank 0; ``None`` on the other ranks."""
        return fn(*args, **kwargs) if self.is_main else None

    def from_main(self, fn: Callable[[], Any]) -> Any:
        """``fn()`` computed on rank 0 and broadcast to every rank (one process: ``fn()``).

        An exception on rank 0 is re-raised there and reported on the other ranks
        (instead of leaving them waiting).
        """
        if not self.enabled:
            return fn()
        import torch.distributed as dist

        box: list[Any] = [None]
        err = None
        if self.is_main:
            try:
                box[0] = ("ok", fn())
            except BaseException as exc:  # noqa: BLE001 -- re-raised below, after the broadcast
                err, box[0] = exc, ("error", f"{type(exc).__name__}: {exc}")
        dist.broadcast_object_list(box, src=0, device=self._comm_device())
        if err is not None:
            raise err
        kind, value = box[0]
        if kind == "error":
            raise RuntimeError(f"rank 0 failed, so rank {self.rank} stops: {value}")
        return value

    def barrier(self) -> None:
        """Wait for every rank (no-op in one process)."""
        if self.enabled:
            import torch.distributed as dist

            dist.barrier()

    def all_reduce(self, tensor: torch.Tensor) -> torch.Tensor:
        """Sum ``tensor`` over the ranks, in place (on the backend's device), and return it."""
        if not self.enabled:
            return tensor
        import torch.distributed as dist

        dev = self._comm_device()
        out = tensor.to(dev)
        dist.all_reduce(out)
        return out.to(tensor.device)

    def stepper(self, **kwargs) -> OPDOptimizationStepper:
        """The trainer's optimiser stepper: :class:`DistributedOPDStepper` in a process group."""
        if self.enabled:
            return DistributedOPDStepper(dist=self, **kwargs)
        return OPDOptimizationStepper(**kwargs)

    def shutdown(self) -> None:
        """Destroy the process group if :meth:`from_env` created it."""
        if self.started_group:
            _destroy_group()
            self.started_group = False

    def _comm_device(self) -> torch.device:
        if backend_for(self.device) == "nccl":
            return torch.device("cuda", torch.cuda.current_device())
        return torch.device("cpu")


def _init_group(backend: str) -> None:
    """``init_process_group`` from the ``env://`` variables, one rendezvous per torchrun attempt.

    ``torchrun``'s agent store outlives a restart, and the restarted ranks would read the
    dead ranks' gloo addresses from it (``Connection refused``: pytorch/pytorch#167288);
    under ``torchrun`` each attempt therefore meets under its own store prefix.
    """
    import torch.distributed as dist

    attempt = os.environ.get("TORCHELASTIC_RESTART_COUNT")
    if attempt is None or "MASTER_ADDR" not in os.environ:
        dist.init_process_group(backend=backend)
        return
    from datetime import timedelta

    rank, world = int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"])
    agent = os.environ.get("TORCHELASTIC_USE_AGENT_STORE") == str(True)
    store = dist.TCPStore(os.environ["MASTER_ADDR"], int(os.environ["MASTER_PORT"]), world,
                          is_master=not agent and rank == 0, timeout=timedelta(minutes=30))  # fmt: skip
    store = dist.PrefixStore(f"torchrl_wamopd/attempt_{attempt}", store)
    dist.init_process_group(backend=backend, store=store, rank=rank, world_size=world)


def _destroy_group() -> None:
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def _ddp_kwargs() -> dict[str, Any]:
    """DDP's "do not re-broadcast buffers at every forward" switch, under its current name."""
    from torch.nn.parallel import DistributedDataParallel

    params = inspect.signature(DistributedDataParallel.__init__).parameters
    return {"forward_sync_buffers" if "forward_sync_buffers" in params else "broadcast_buffers":
            False}  # fmt: skip


class DistributedOPDStepper(OPDOptimizationStepper):
    """One data-parallel OPD step: this rank's shard of the global minibatch under DDP.

    Each rank runs the trainer's loss module, wrapped once in
    :class:`~torch.nn.parallel.DistributedDataParallel`, on its rows of the minibatch
    (:func:`shard_bounds`). Its mean losses are scaled by ``N * (its loss weights) /
    (the global loss weights)`` (:func:`term_weights`; one small all-reduce), so DDP's
    gradient average equals the gradient of the whole minibatch's loss, uneven or
    masked shards included. The logged and returned losses are the global minibatch's;
    the gradient-interaction diagnostic uses the all-reduced per-term gradients. Every
    rank then clips, guards against a non-finite loss or gradient and steps AdamW on the
    same gradients, so the adapters stay identical on every rank.

    Keyword Args:
        dist: the :class:`OPDDistributed` of this process.
        **kwargs: :class:`~torchrl_wamopd.trainers.opd_stepper.OPDOptimizationStepper`'s.
    """

    def __init__(self, *, dist: OPDDistributed, **kwargs):
        super().__init__(**kwargs)
        self.dist = dist
        self._ddp = None
        self._wrapped = None

    def wrap(self, loss_module: torch.nn.Module):
        """The DDP wrapper of ``loss_module`` (built once; it broadcasts rank 0's state)."""
        if self._ddp is None or self._wrapped is not loss_module:
            from torch.nn.parallel import DistributedDataParallel

            dev = self.dist.device
            ids = [dev.index if dev.index is not None else self.dist.local_rank] \
                if dev.type == "cuda" else None  # fmt: skip
            self._ddp = DistributedDataParallel(loss_module, device_ids=ids, **_ddp_kwargs())
            self._wrapped = loss_module
        return self._ddp

    def step(self, trainer: Any, sub_batch: TensorDictBase) -> TensorDictBase:
        loss_module = trainer.loss_module
        if getattr(loss_module, "reduction", "mean") != "mean":
            raise ValueError("data-parallel OPD needs the loss's reduction='mean'")
        ddp = self.wrap(loss_module)
        n, world = sub_batch.shape[0], self.dist.world_size
        lo, hi = shard_bounds(n, world, self.dist.rank)
        # an empty shard still runs (one row, weight 0): every rank joins DDP's all-reduce
        local = sub_batch[lo:hi] if hi > lo else sub_batch[:1]
        wv, wa = term_weights(loss_module, local) if hi > lo else (0.0, 0.0)
        losses = ddp(local)
        keys = [k for k in losses.keys() if losses.get(k).numel() == 1]
        unknown = [k for k in keys if k not in VIDEO_TERMS + ACTION_TERMS]
        if unknown:
            raise ValueError(f"data-parallel OPD cannot weight the loss entries {unknown}")
        weight = {k: wv if k in VIDEO_TERMS else wa for k in keys}
        stats = torch.tensor([wv, wa], dtype=torch.float64)
        sums = torch.stack([losses.get(k).detach().double().cpu() * weight[k] for k in keys])
        stats = self.dist.all_reduce(torch.cat([stats, sums]))
        total_w = {"v": max(float(stats[0]), 1e-12), "a": max(float(stats[1]), 1e-12)}
        scale = {"v": world * wv / total_w["v"], "a": world * wa / total_w["a"]}
        term = {k: "v" if k in VIDEO_TERMS else "a" for k in keys}
        glob = {k: (stats[2 + i] / total_w[term[k]]).float() for i, k in enumerate(keys)}
        scaled = {k: losses.get(k) * scale[term[k]] for k in keys if k.startswith("loss_")}
        metrics = {}
        if self.grad_interaction_every and self.steps % self.grad_interaction_every == 0:
            metrics["grad_cosine_video_action"] = self._grad_cosine(scaled)
        total = sum(glob[k] for k in scaled)
        sum(scaled.values()).backward()  # DDP: the mean over ranks = the global gradient
        gn = torch.tensor(float("nan"))
        stepped = False
        if torch.isfinite(total):
            gn, stepped = self.clipped_step(trainer.optimizer)
        if not stepped:  # a non-finite loss or gradient: no update on any rank
            self.skipped += 1
            metrics["skipped_nonfinite"] = torch.as_tensor(float(self.skipped))
        trainer.optimizer.zero_grad(set_to_none=True)
        if self.ema is not None:
            self.ema.update()
        self.steps += 1
        out = TensorDict({k: glob[k] for k in keys}, batch_size=[])
        out.set("loss_total", total.detach())
        out.set("grad_norm", torch.as_tensor(float(gn)))
        if self.log_scalars is not None:
            scalars = dict(out.items()) | metrics
            self.log_scalars({f"train/{k}": float(v) for k, v in scalars.items()}, step=self.steps)
        return out

    def _grad_cosine(self, scaled: dict[str, torch.Tensor]) -> torch.Tensor:
        """cos(grad L_video, grad L_action) of the global minibatch (all-reduced gradients)."""

        def flat_grad(key):
            loss = scaled.get(key)
            if loss is None or not loss.requires_grad:
                return torch.zeros(sum(p.numel() for p in self.params))
            grads = torch.autograd.grad(loss, self.params, retain_graph=True, allow_unused=True)
            return torch.cat([(g if g is not None else torch.zeros_like(p)).reshape(-1).cpu()
                              for g, p in zip(grads, self.params)])  # fmt: skip

        both = self.dist.all_reduce(
            torch.stack([flat_grad("loss_video"), flat_grad("loss_action")])
        )
        return torch.nn.functional.cosine_similarity(both[0], both[1], dim=0, eps=1e-12).detach()
