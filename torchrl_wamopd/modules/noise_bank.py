"""LockedNoiseBank: the same noise for the same (task, seed, role, chunk, bank) everywhere."""

from __future__ import annotations

import hashlib
import numbers
from collections.abc import Mapping, Sequence

import torch
from tensordict import TensorDict
from tensordict.utils import NestedKey

from torchrl_wamopd.utils.checks import check_int
from torchrl_wamopd.utils.keys import encode_parts

__all__ = ["LockedNoiseBank"]


def _check_shape(shape) -> tuple[int, ...]:
    if isinstance(shape, (str, bytes)) or not isinstance(shape, Sequence):
        raise TypeError(f"LockedNoiseBank shape must be a sequence of ints, got {shape!r}")
    return tuple(check_int(s, f"LockedNoiseBank shape {tuple(shape)} entry", low=1) for s in shape)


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
        >>> bank.noise(seed=-1, role="action", chunk_index=0, shape=(8, 8))
        Traceback (most recent call last):
        ...
        ValueError: LockedNoiseBank seed must be >= 0, got -1
    """

    def __init__(self, task: str, bank_id: int | str = 0):
        if not isinstance(task, str) or not task.strip():
            raise TypeError(f"LockedNoiseBank task must be a non-empty str, got {task!r}")
        if isinstance(bank_id, bool) or not isinstance(bank_id, (numbers.Integral, str)):
            raise TypeError(
                f"LockedNoiseBank bank_id must be an int >= 0 or a name, got {bank_id!r}"
            )
        if isinstance(bank_id, str) and not bank_id:
            raise ValueError("LockedNoiseBank bank_id must not be an empty name")
        if isinstance(bank_id, str) and bank_id.strip().lstrip("+-").isdigit():
            # str(bank_id) is part of the noise key: the name "0" would replay bank 0's noise
            raise ValueError(
                f"LockedNoiseBank bank_id {bank_id!r} is a name that reads as a number; "
                f"pass the int {int(bank_id)} for that bank, or a name with a letter"
            )
        if isinstance(bank_id, numbers.Integral):
            bank_id = check_int(bank_id, "LockedNoiseBank bank_id", low=0)
        self.task = task
        self.bank_id = bank_id

    def __repr__(self) -> str:
        return f"{type(self).__name__}(task={self.task!r}, bank_id={self.bank_id!r})"

    def key_seed(self, *, seed: int, role: str, chunk_index: int, shape: Sequence[int]) -> int:
        """The 63-bit generator seed of one noise tensor."""
        # seeds and chunk indices are hash inputs, not generator seeds: any int >= 0 works
        # (the labeller keys a context by a 56-bit hash with chunk_index -1)
        seed = check_int(seed, "LockedNoiseBank seed", low=0)
        if not isinstance(role, str) or not role:
            raise TypeError(f"LockedNoiseBank role must be a non-empty str, got {role!r}")
        chunk_index = check_int(chunk_index, "LockedNoiseBank chunk_index", low=-1)
        shape = _check_shape(shape)
        names = (self.task, str(self.bank_id), role)
        if any("|" in n for n in names):  # length-prefixed: "a|b" + "c" is not "a" + "b|c"
            # (0xff never occurs in UTF-8 text, so these never meet the plain keys below)
            data = b"\xff" + encode_parts(*names, int(seed), int(chunk_index), *map(int, shape))
        else:  # names without the separator: the original text, so banks keep their noise
            data = "|".join(
                [self.task, str(self.bank_id), str(int(seed)), role, str(int(chunk_index)),
                 "x".join(str(int(s)) for s in shape)]
            ).encode("utf-8")  # fmt: skip
        digest = hashlib.sha256(data).digest()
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
        if not isinstance(dtype, torch.dtype) or not dtype.is_floating_point:
            raise TypeError(f"LockedNoiseBank dtype must be a floating torch.dtype, got {dtype!r}")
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
        if isinstance(seeds, (str, bytes)) or not isinstance(seeds, Sequence) or not seeds:
            raise ValueError(
                f"LockedNoiseBank.batch seeds must be a non-empty sequence, got {seeds!r}"
            )
        if not isinstance(shapes, Mapping):
            raise TypeError(f"LockedNoiseBank.batch shapes must map keys to shapes, got {shapes!r}")
        out = TensorDict({}, batch_size=[len(seeds)], device=device)
        for key, shape in shapes.items():
            if isinstance(key, tuple) and not key:
                raise ValueError("LockedNoiseBank.batch shapes has an empty key ()")
            role = key[-1] if isinstance(key, tuple) else key
            draws = [
                self.noise(seed=s, role=role, chunk_index=chunk_index, shape=shape) for s in seeds
            ]
            out.set(
                key, torch.stack(draws).to(device) if device is not None else torch.stack(draws)
            )
        return out
