"""Pieces of :class:`~torchrl_wamopd.trainers.OPDTrainer` that stand alone: its optimiser
step on TorchRL's ``OptimizationStepper``, its logger factory and its seed mixer.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.trainers.trainers import OptimizationStepper

from torchrl_wamopd.objectives import gradient_interaction

__all__ = ["OPDOptimizationStepper", "make_logger", "mix_seed"]


def mix_seed(*parts: int) -> int:
    """A 63-bit seed from integers (stable across processes)."""
    text = "|".join(str(int(p)) for p in parts)
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "little") >> 1


def make_logger(kind: str, out_dir: str | Path, *, exp_name: str = "opd"):
    """A TorchRL logger (``"csv"``, ``"tensorboard"`` or ``"wandb"``) writing under ``out_dir``.

    Examples:
        >>> import tempfile
        >>> make_logger("csv", tempfile.mkdtemp()).__class__.__name__
        'CSVLogger'
    """
    from torchrl.record.loggers import CSVLogger

    if kind == "csv":
        return CSVLogger(exp_name=exp_name, log_dir=str(out_dir))
    if kind == "tensorboard":
        from torchrl.record.loggers import TensorboardLogger

        return TensorboardLogger(exp_name=exp_name, log_dir=str(out_dir))
    if kind == "wandb":
        from torchrl.record.loggers import WandbLogger

        return WandbLogger(exp_name=exp_name, save_dir=str(out_dir), offline=True)
    raise ValueError(f"logger must be 'csv', 'tensorboard' or 'wandb', got {kind!r}")


class OPDOptimizationStepper(OptimizationStepper):
    """One OPD optimiser step: loss, optional gradient-interaction diagnostic, update.

    Keyword Args:
        params: the trainable (LoRA) parameters.
        grad_interaction_every: compute the video/action gradient cosine every N steps
            (0 disables it).
        clip_norm: gradient-norm clipping (``None``: no clipping).
        ema: an :class:`~torchrl_wamopd.trainers.opd_ema.AdapterEMA` updated after
            every step (``None``: no averaging).
        log_scalars: ``(values, step=...) -> None`` that logs each step's scalars as
            ``train/*`` (``None``: they are only returned), e.g.
            :meth:`~torchrl_wamopd.trainers.OPDTrainer.log_scalars`.

    :meth:`step` reads the trainer's ``loss_module`` and ``optimizer``.

    A step whose loss or gradient norm is NaN / inf updates nothing; it is counted in
    ``skipped`` and logged as ``train/skipped_nonfinite``.
    """

    def __init__(
        self,
        *,
        params: list[torch.nn.Parameter],
        grad_interaction_every: int = 10,
        clip_norm: float | None = 1.0,
        ema=None,
        log_scalars: Callable[..., None] | None = None,
    ):
        self.params = list(params)
        self.log_scalars = log_scalars
        self.grad_interaction_every = int(grad_interaction_every)
        self.clip_norm = clip_norm
        self.ema = ema
        self.steps = 0
        self.skipped = 0  # steps skipped for a non-finite loss or gradient

    def step(self, trainer: Any, sub_batch: TensorDictBase) -> TensorDictBase:
        losses = trainer.loss_module(sub_batch)
        metrics = {}
        if self.grad_interaction_every and self.steps % self.grad_interaction_every == 0:
            gi = gradient_interaction(losses, self.params)
            metrics["grad_cosine_video_action"] = torch.as_tensor(float(gi))
        total = sum(v for k, v in losses.items() if k.startswith("loss_"))
        if torch.isfinite(total):
            total.backward()
            gn, stepped = self.clipped_step(trainer.optimizer)
            if not stepped:  # a non-finite gradient would poison AdamW's moments: skip the update
                self.skipped += 1
                metrics["skipped_nonfinite"] = torch.as_tensor(float(self.skipped))
        else:  # NaN / inf loss: no update (counted and logged, never propagated)
            gn = torch.tensor(float("nan"))
            self.skipped += 1
            metrics["skipped_nonfinite"] = torch.as_tensor(float(self.skipped))
        trainer.optimizer.zero_grad(set_to_none=True)
        if self.ema is not None:
            self.ema.update()
        self.steps += 1
        out = losses.detach().clone()
        out.set("loss_total", total.detach())
        out.set("grad_norm", torch.as_tensor(float(gn)))
        if self.log_scalars is not None:
            scalars = {k: v for k, v in out.items() if v.numel() == 1} | metrics
            self.log_scalars({f"train/{k}": float(v) for k, v in scalars.items()}, step=self.steps)
        # (the every-N metrics are logged, not returned: a trainer averages the returned
        # entries over an epoch's steps and needs the same keys at every step)
        return out

    def clipped_step(self, optimizer) -> tuple[torch.Tensor, bool]:
        """Clip (or measure) the adapter gradient norm; step ``optimizer`` only if it is finite.

        Returns:
            ``(gradient norm, whether the optimiser stepped)``.
        """
        if self.clip_norm is not None:
            gn = torch.nn.utils.clip_grad_norm_(self.params, self.clip_norm)
        else:
            gn = torch.sqrt(sum(p.grad.pow(2).sum() for p in self.params if p.grad is not None))
        if torch.isfinite(gn):
            optimizer.step()
            return gn, True
        return gn, False

    def state_dict(self) -> dict[str, Any]:
        return {"steps": self.steps, "skipped": self.skipped}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.steps = int(state_dict.get("steps", 0))
        self.skipped = int(state_dict.get("skipped", 0))
