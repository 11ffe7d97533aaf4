"""The tensor side of the WAM losses: key views, penalties, masked reductions, the base class."""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from torchrl_wamopd.objectives._common import PENALTIES, required_in_keys


def get_key(td: TensorDictBase, key: NestedKey, owner: str) -> torch.Tensor:
    """``td[key]`` or a KeyError naming the key."""
    value = td.get(key, None)
    if value is None:
        raise KeyError(f"{owner} needs the key {key!r}, missing from the input TensorDict")
    return value


def model_view(model, td: TensorDictBase, keys, owner: str) -> TensorDict:
    """The model's inputs read under the loss's (renamable) keys, stored under the model's keys."""
    mk = model.keys
    pairs = [
        (keys.hist_latents, mk.hist_latents),
        (keys.hist_actions, mk.hist_actions),
        (keys.hist_mask, mk.hist_mask),
    ]
    c = model.config
    if c.proprio_dim > 0:
        pairs.append((keys.proprio, mk.proprio))
    if c.task_cond_dim > 0:
        pairs.append((keys.task_cond, mk.task_cond))
    out = TensorDict({}, batch_size=td.batch_size, device=td.device)
    for src, dst in pairs:
        out.set(dst, get_key(td, src, owner))
    return out


def penalty(err: torch.Tensor, kind: str, delta: float) -> torch.Tensor:
    """Elementwise penalty: pseudo-Huber ``d^2 (sqrt(1 + (e/d)^2) - 1)`` (paper eq. objective), Huber, or L2."""
    if kind == "pseudo_huber":
        return delta**2 * (torch.sqrt(1 + (err / delta) ** 2) - 1)
    if kind == "huber":
        a = err.abs()
        return torch.where(a <= delta, 0.5 * err**2, delta * (a - 0.5 * delta))
    if kind == "l2":
        return err**2
    raise ValueError(f"penalty must be one of {PENALTIES}, got {kind!r}")


def masked_reduce(
    values: torch.Tensor, weight: torch.Tensor | None, reduction: str
) -> torch.Tensor:
    """Reduce ``values`` ``[B, ...]`` with a broadcastable 0/1 ``weight``.

    ``"mean"``: weighted mean over all elements; ``"sum"``: weighted sum; ``"none"``:
    the weighted per-sample mean ``[B]``.
    """
    w = torch.ones_like(values) if weight is None else weight.to(values.dtype).expand_as(values)
    if reduction == "mean":
        return (values * w).sum() / w.sum().clamp_min(1e-12)
    if reduction == "sum":
        return (values * w).sum()
    if reduction == "none":
        return (values * w).flatten(1).sum(1) / w.flatten(1).sum(1).clamp_min(1e-12)
    raise ValueError(f"reduction must be 'mean', 'sum' or 'none', got {reduction!r}")


def sample_weight(td: TensorDictBase, keys, batch: int, device) -> torch.Tensor:
    """``[B]`` weight: 0 for collector padding (``("collector", "mask")``) and empty histories."""
    w = torch.ones(batch, device=device)
    cmask = td.get(keys.collector_mask, None)
    if cmask is not None:
        w = w * cmask.reshape(batch).to(w.dtype)
    hmask = td.get(keys.hist_mask, None)
    if hmask is not None:
        w = w * hmask.reshape(batch, -1).any(-1).to(w.dtype)
    return w


def shift_sigma(u: torch.Tensor, shift: float) -> torch.Tensor:
    """Flow schedule shift ``shift * u / (1 + (shift - 1) u)``."""
    return shift * u / (1 + (shift - 1) * u)


class WAMLoss(LossModule):
    """What the WAM losses share: derived ``in_keys``, no value estimator, input-or-drawn noise.

    Subclasses set ``_network`` (the attribute holding the trained WAM) and
    ``_optional_keys`` (the ``_AcceptedKeys`` fields they read only when present).
    """

    _network: str = "student_network"
    _optional_keys: frozenset[str] = frozenset()

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @property
    def in_keys(self) -> list[NestedKey]:
        """The keys read, derived from ``_AcceptedKeys`` (renames and the model's inputs)."""
        return required_in_keys(self.tensor_keys, self._optional_keys, getattr(self, self._network))

    def _draw(self, td: TensorDictBase, key: NestedKey, shape, device) -> torch.Tensor:
        """``td[key]`` reshaped to ``shape`` when present, else standard normal noise."""
        value = td.get(key, None)
        if value is not None:
            return value.reshape(shape).to(device)
        return torch.randn(shape, generator=self.generator).to(device)
