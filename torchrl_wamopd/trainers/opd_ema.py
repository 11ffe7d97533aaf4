"""Polyak (exponential moving) averaging of the JointLoRA adapters during OPD.

With ``OPDConfig.optim.ema_decay > 0`` the trainer keeps an average of the adapter weights
over its optimiser steps, and that average is the *policy*: the student that collects
the next round, is screened, is checkpointed (``adapters.safetensors``) and can be
selected. The optimiser keeps stepping the raw weights, which each checkpoint stores
beside it (``train_adapters.safetensors``) so a resumed run continues exactly. The
average costs no env step.
"""

from __future__ import annotations

from pathlib import Path

import torch

__all__ = ["AdapterEMA"]

#: the checkpoint file holding the raw (optimised) adapters while the average is the policy
TRAIN_ADAPTERS = "train_adapters.safetensors"


class AdapterEMA:
    """An exponential moving average of named parameters, swappable into the model.

    After update ``n`` (0-based) the average is ``s <- d_n s + (1 - d_n) p`` with
    ``d_n = min(decay, (1 + n) / (10 + n))``: the usual warm-up, so the first updates
    are not dominated by the starting weights.

    Args:
        named_params: ``(name, parameter)`` pairs, e.g.
            :func:`~torchrl_wamopd.modules.lora_parameters`.

    Keyword Args:
        decay: the decay cap, in ``(0, 1)``.

    Examples:
        >>> p = torch.nn.Parameter(torch.zeros(2))
        >>> ema = AdapterEMA([("w", p)], decay=0.9)
        >>> with torch.no_grad():
        ...     _ = p.fill_(1.0)
        >>> ema.update(); ema.update()  # d_0 = 0.1, d_1 = 2 / 11
        >>> ema.shadow["w"]
        tensor([0.9818, 0.9818])
        >>> ema.to_model(); p.data, ema.in_model
        (tensor([0.9818, 0.9818]), True)
        >>> ema.restore(); p.data
        tensor([1., 1.])
    """

    def __init__(self, named_params, *, decay: float):
        decay = float(decay)
        if not 0.0 < decay < 1.0:
            raise ValueError(f"AdapterEMA decay must be in (0, 1), got {decay}")
        self.params = dict(named_params)
        if not self.params:
            raise ValueError("AdapterEMA needs at least one parameter")
        self.decay = decay
        self.updates = 0
        self.shadow = {n: p.detach().clone() for n, p in self.params.items()}
        self._stash: dict[str, torch.Tensor] | None = None

    @property
    def in_model(self) -> bool:
        """Whether the model holds the average (the raw weights are stashed)."""
        return self._stash is not None

    def current_decay(self) -> float:
        """The decay the next :meth:`update` applies."""
        return min(self.decay, (1.0 + self.updates) / (10.0 + self.updates))

    @torch.no_grad()
    def update(self) -> None:
        """Fold the model's current (raw) weights into the average."""
        if self.in_model:
            raise RuntimeError("AdapterEMA.update while the average is in the model")
        w = 1.0 - self.current_decay()
        for n, p in self.params.items():
            self.shadow[n].lerp_(p.detach(), w)
        self.updates += 1

    @torch.no_grad()
    def to_model(self) -> None:
        """Put the average into the model (the policy); the raw weights are stashed."""
        if self.in_model:
            return
        self._stash = {n: p.detach().clone() for n, p in self.params.items()}
        for n, p in self.params.items():
            p.copy_(self.shadow[n])

    @torch.no_grad()
    def restore(self) -> None:
        """Put the raw weights back for the optimiser (a no-op if they are in)."""
        if not self.in_model:
            return
        for n, p in self.params.items():
            p.copy_(self._stash[n])
        self._stash = None

    def raw_weights(self) -> dict[str, torch.Tensor]:
        """The raw (optimised) weights, wherever they are now."""
        src = self._stash if self.in_model else {n: p.detach() for n, p in self.params.items()}
        return {n: t.contiguous().clone() for n, t in src.items()}

    def save_raw(self, path: str | Path) -> Path:
        """Write the raw weights to a safetensors file (the average is the model's file;
        the update count is the caller's to keep, e.g. in a checkpoint's ``state.json``)."""
        from safetensors.torch import save_file

        from torchrl_wamopd.utils.io import atomic_file

        path = Path(path)
        weights = self.raw_weights()
        with atomic_file(path) as tmp:  # all or nothing: a failed write keeps the old file
            save_file(weights, str(tmp))
        return path

    @torch.no_grad()
    def load(self, raw_path: str | Path, *, updates: int) -> None:
        """Resume: the model holds a checkpoint's average; ``raw_path`` its raw weights.

        Afterwards the average is the model's weights and in the model, as at the end of
        the iteration that wrote the checkpoint. Errors name the file and key.
        """
        from torchrl_wamopd.models._checkpoint import load_tensors

        raw_path = Path(raw_path)
        raw = load_tensors(raw_path)
        if set(raw) != set(self.params):
            missing, extra = (
                sorted(set(self.params) - set(raw)),
                sorted(set(raw) - set(self.params)),
            )
            raise ValueError(f"{raw_path}: adapters missing {missing[:3]}, unexpected {extra[:3]}")
        for n, p in self.params.items():
            if raw[n].shape != p.shape:
                raise ValueError(
                    f"{raw_path}: {n} has shape {tuple(raw[n].shape)}, the model {tuple(p.shape)}"
                )
        self.shadow = {n: p.detach().clone() for n, p in self.params.items()}
        self._stash = {n: raw[n].to(p.dtype).clone() for n, p in self.params.items()}
        self.updates = int(updates)
