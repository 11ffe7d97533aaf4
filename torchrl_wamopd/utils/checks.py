"""Argument checks shared by the configs and constructors: errors name argument, value, range.

Every check returns the (normalised) value, so a ``__post_init__`` reads
``self.epochs = check_int(self.epochs, "OPDConfig.epochs", low=1)``.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Sequence
from typing import Any

__all__ = [
    "DEMO_SEEDS",
    "HELD_OUT_SEEDS",
    "SCREENING_SEEDS",
    "SEED_HIGH",
    "check_bool",
    "check_choice",
    "check_float",
    "check_int",
    "check_seed",
    "check_seeds",
    "check_tasks",
    "check_tensor",
    "screening_seeds",
]

#: Seeds live in ``[0, SEED_HIGH)``: what numpy's and ManiSkill's generators accept.
SEED_HIGH = 2**32

#: The scene-seed splits, disjoint by construction: demonstrations, screening
#: (checkpoint selection) and held-out evaluation (``EVAL_SEED_BASE = 1_000_000``).
DEMO_SEEDS = range(0, 900_000)
SCREENING_SEEDS = range(900_000, 1_000_000)
HELD_OUT_SEEDS = range(1_000_000, SEED_HIGH)


def screening_seeds(n: int = 10) -> tuple[int, ...]:
    """The first ``n`` seeds of :data:`SCREENING_SEEDS` (the configs' default is 10).

    Examples:
        >>> screening_seeds(2)
        (900000, 900001)
    """
    n = check_int(n, "screening scenes", low=1, high=len(SCREENING_SEEDS))
    return tuple(SCREENING_SEEDS[:n])


def check_int(value: Any, name: str, *, low: int | None = None, high: int | None = None) -> int:
    """``value`` as an ``int`` in ``[low, high]``; bools and non-integral floats are refused.

    Examples:
        >>> check_int(3, "epochs", low=1)
        3
        >>> check_int(2.5, "epochs", low=1)
        Traceback (most recent call last):
        ...
        TypeError: epochs must be an int, got 2.5 (float)
        >>> check_int(0, "epochs", low=1)
        Traceback (most recent call last):
        ...
        ValueError: epochs must be >= 1, got 0
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an int, got {value!r} ({type(value).__name__})")
    value = int(value)
    if low is not None and value < low:
        raise ValueError(f"{name} must be >= {low}, got {value}")
    if high is not None and value > high:
        raise ValueError(f"{name} must be <= {high}, got {value}")
    return value


def check_float(
    value: Any,
    name: str,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """``value`` as a finite ``float`` in the given range (``*_open``: bound excluded).

    Examples:
        >>> check_float(1e-3, "lr", low=0.0, low_open=True)
        0.001
        >>> check_float(float("nan"), "lr")
        Traceback (most recent call last):
        ...
        ValueError: lr must be a finite number, got nan
        >>> check_float(-1.0, "video_coeff", low=0.0)
        Traceback (most recent call last):
        ...
        ValueError: video_coeff must be >= 0.0, got -1.0
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a number, got {value!r} ({type(value).__name__})")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    if low is not None and (value <= low if low_open else value < low):
        raise ValueError(f"{name} must be {'>' if low_open else '>='} {low}, got {value!r}")
    if high is not None and (value >= high if high_open else value > high):
        raise ValueError(f"{name} must be {'<' if high_open else '<='} {high}, got {value!r}")
    return value


def check_bool(value: Any, name: str) -> bool:
    """``value`` if it is a ``bool`` (``0`` / ``"false"`` are refused: they hide typos).

    Examples:
        >>> check_bool("false", "aggregate")
        Traceback (most recent call last):
        ...
        TypeError: aggregate must be a bool, got 'false' (str)
    """
    if not isinstance(value, bool):
        raise TypeError(f"{name} must be a bool, got {value!r} ({type(value).__name__})")
    return value


def check_choice(value: Any, name: str, choices: Sequence[Any]) -> Any:
    """``value`` if it is one of ``choices``.

    Examples:
        >>> check_choice("l3", "penalty", ("pseudo_huber", "huber", "l2"))
        Traceback (most recent call last):
        ...
        ValueError: penalty must be one of ('pseudo_huber', 'huber', 'l2'), got 'l3'
    """
    if value not in tuple(choices):
        raise ValueError(f"{name} must be one of {tuple(choices)}, got {value!r}")
    return value


def check_tasks(value: Any, name: str) -> tuple[str, ...]:
    """The tasks of a multi-task model or release: two or more distinct task ids, as a tuple.

    Examples:
        >>> check_tasks(["PushCube-v1", "PullCube-v1"], "tasks")
        ('PushCube-v1', 'PullCube-v1')
        >>> check_tasks(["PushCube-v1"], "tasks")
        Traceback (most recent call last):
        ...
        ValueError: tasks must name two or more distinct tasks, got ['PushCube-v1']
    """
    if isinstance(value, str) or not all(isinstance(t, str) for t in value):
        raise TypeError(f"{name} must be a list of task ids, got {value!r}")
    tasks = tuple(value)
    if len(tasks) < 2 or len(set(tasks)) != len(tasks):
        raise ValueError(f"{name} must name two or more distinct tasks, got {list(tasks)}")
    return tasks


def check_seed(value: Any, name: str = "seed") -> int:
    """A seed as an ``int`` in ``[0, 2**32)`` (numpy's and ManiSkill's range).

    Examples:
        >>> check_seed(2**32, "seed")
        Traceback (most recent call last):
        ...
        ValueError: seed must be in [0, 2**32), got 4294967296
    """
    try:
        value = check_int(value, name)
    except TypeError as err:
        raise TypeError(f"{name} must be an int seed, got {value!r}") from err
    if not 0 <= value < SEED_HIGH:
        raise ValueError(f"{name} must be in [0, 2**32), got {value}")
    return value


def check_seeds(
    values: Iterable[Any], name: str, *, unique: bool = True, split: range | None = None
) -> tuple[int, ...]:
    """A tuple of seeds, each checked by :func:`check_seed` (``unique``: no repeats).

    ``split`` (e.g. :data:`SCREENING_SEEDS`) is the range every seed must lie in, so a
    screening seed can never be a held-out one.

    Examples:
        >>> check_seeds([1, 2], "screening_seeds")
        (1, 2)
        >>> check_seeds([1, 1], "screening_seeds")
        Traceback (most recent call last):
        ...
        ValueError: screening_seeds has repeated entries [1]
        >>> check_seeds([1_000_000], "screening_seeds", split=SCREENING_SEEDS)
        Traceback (most recent call last):
        ...
        ValueError: screening_seeds[0] = 1000000 is outside its split [900000, 1000000) ...
    """
    if isinstance(values, (str, bytes)) or not isinstance(values, Iterable):
        raise TypeError(f"{name} must be a sequence of int seeds, got {values!r}")
    out = tuple(check_seed(v, f"{name}[{i}]") for i, v in enumerate(values))
    if unique and len(set(out)) != len(out):
        rep = sorted({s for s in out if out.count(s) > 1})
        raise ValueError(f"{name} has repeated entries {rep}")
    if split is not None:
        for i, v in enumerate(out):
            if v not in split:
                raise ValueError(
                    f"{name}[{i}] = {v} is outside its split [{split.start}, {split.stop}) "
                    "(demo / screening / held-out seeds must not overlap)"
                )
    return out


def check_tensor(
    value: Any,
    name: str,
    *,
    shape: Sequence[int | None] | None = None,
    kind: str | None = None,
    finite: bool = False,
) -> Any:
    """``value`` if it is a tensor of ``shape`` (``None``: any size), ``kind`` and finite.

    ``kind`` is ``"float"``, ``"bool"`` or ``"int"`` (any width). The shape is checked
    dimension by dimension, never by element count, so a layout error names the key.

    Examples:
        >>> import torch
        >>> check_tensor(torch.zeros(2, 3), "proprio", shape=(None, 3), kind="float").shape
        torch.Size([2, 3])
        >>> check_tensor(torch.zeros(2, 4), "proprio", shape=(None, 3))
        Traceback (most recent call last):
        ...
        ValueError: proprio must have shape [*, 3], got [2, 4]
        >>> check_tensor(torch.tensor([float("nan")]), "proprio", finite=True)
        Traceback (most recent call last):
        ...
        ValueError: proprio holds NaN or inf (1 of 1 entries)
    """
    import torch

    if not isinstance(value, torch.Tensor):
        raise TypeError(f"{name} must be a tensor, got {type(value).__name__}")
    if shape is not None and (
        value.ndim != len(shape)
        or any(w is not None and g != w for g, w in zip(value.shape, shape))
    ):
        want = ", ".join("*" if w is None else str(w) for w in shape)
        raise ValueError(f"{name} must have shape [{want}], got {list(value.shape)}")
    if kind is not None:
        ok = {"float": value.is_floating_point(), "bool": value.dtype == torch.bool,
              "int": not value.is_floating_point() and not value.is_complex()
              and value.dtype != torch.bool}[kind]  # fmt: skip
        if not ok:
            article = "an" if kind == "int" else "a"
            raise TypeError(f"{name} must be {article} {kind} tensor, got {value.dtype}")
    if finite and value.is_floating_point() and value.device.type != "meta":
        bad = ~torch.isfinite(value)
        if bool(bad.any()):
            raise ValueError(
                f"{name} holds NaN or inf ({int(bad.sum())} of {value.numel()} entries)"
            )
    return value
