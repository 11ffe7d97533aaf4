"""LockedNoiseBank: the same noise for the same (task, seed, role, chunk, bank) everywhere."""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence

import torch
from tensordict import TensorDict
from tensordict.utils import NestedKey

__all__ = ["LockedNoiseBank"]


class LockedNoiseBank:
    """Deterministic Gaussian noise keyed by ``(task, bank_id, seed, role, chunk_index, shape)``.

    The key is hashed with SHA-256 and the first 8 bytes seed a fresh CPU
    ``torch.Generator``, so the tensor is identical across processes, machines and call
    orders (no global RNG is touched). This is what makes a paired evaluation replay
    identical sampler noise for two policies.

    Args:
        task: task name, e.g. ``"PickCube-v1"``.
        bank_id: which bank (e.g. 0 and 1 for the paper's two noise banks).

    Examples:
        >>> bank = LockedNoiseBank("PickCube-v1", 0)
        >>> a = bank.noise(seed=3, role="action", chunk_index=0, shape=(8, 8))
        >>> torch.equal(a, bank.noise(seed=3, role="action", chunk_index=0, shape=(8, 8)))
        True
        >>> torch.equal(a, bank.noise(seed=3, role="action", chunk_index=1, shape=(8, 8)))
        False
    """

    def __init__(self, task: str, bank_id: int | str = 0):
        self.task = str(task)
        self.bank_id = bank_id

    def __repr__(self) -> str:
        return f"{type(self).__name__}(task={self.task!r}, bank_id={self.bank_id!r})"

    def key_seed(self, *, seed: int, role: str, chunk_index: int, shape: Sequence[int]) -> int:
        """The 63-bit generator seed of one noise tensor."""
        text = "|".join(
            [self.task, str(self.bank_id), str(int(seed)), str(role), str(int(chunk_index)),
             "x".join(str(int(s)) for s in shape)]
        )  # fmt: skip
        digest = hashlib.sha256(text.encode("utf-8")).digest()
        return int.from_bytes(digest[:8], "little") & ((1 << 63) - 1)

    def noise(
        self,
        *,
        seed: int,
        role: str,
        chunk_index: int,
        shape: Sequence[int],
        dtype: torch.dtype = torch.float32,
        device: torch.device | str | None = None,
    ) -> torch.Tensor:
        """Standard normal tensor of ``shape`` for this key (drawn on CPU, then moved)."""
        gen = torch.Generator().manual_seed(
            self.key_seed(seed=seed, role=role, chunk_index=chunk_index, shape=shape)
        )
        out = torch.randn(tuple(int(s) for s in shape), generator=gen, dtype=dtype)
        return out if device is None else out.to(device)

    def batch(
        self,
        *,
        seeds: Sequence[int],
        chunk_index: int,
        shapes: Mapping[NestedKey, Sequence[int]],
        device: torch.device | str | None = None,
    ) -> TensorDict:
        """A TensorDict ``[len(seeds)]`` with one noise entry per key of ``shapes``.

        The role is the last element of the key (``("noise", "video")`` -> ``"video"``),
        so ``bank.batch(seeds=..., chunk_index=t, shapes=policy.noise_shapes)`` can be
        merged straight into the policy input.

        Examples:
            >>> bank = LockedNoiseBank("PickCube-v1", 1)
            >>> td = bank.batch(seeds=[0, 1], chunk_index=0, shapes={("noise", "action"): (2, 3)})
            >>> td["noise", "action"].shape
            torch.Size([2, 2, 3])
        """
        out = TensorDict({}, batch_size=[len(seeds)], device=device)
        for key, shape in shapes.items():
            role = key[-1] if isinstance(key, tuple) else key
            draws = [
                self.noise(seed=s, role=role, chunk_index=chunk_index, shape=shape) for s in seeds
            ]
            out.set(
                key, torch.stack(draws).to(device) if device is not None else torch.stack(draws)
            )
        return out
