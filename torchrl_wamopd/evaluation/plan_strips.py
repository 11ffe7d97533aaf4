"""Collect video-plan strips during a paired evaluation.

:class:`PlanStripRecorder` is an ``on_step`` hook for
:func:`~torchrl_wamopd.evaluation.paired_evaluate`: for a few units it keeps,
per macro-step, the student's decoded plan, the teacher's decoded plan for the
same history and the real next frame, then writes one
:func:`~torchrl_wamopd.evaluation.plot_plan_strip` PNG per unit.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from torchrl_wamopd.evaluation.plots import plot_plan_strip

__all__ = ["PlanStripRecorder", "to_uint8_frames"]


def to_uint8_frames(frames: Any) -> np.ndarray:
    """uint8 ``[*, H, W, 3]`` from uint8 ``[*, H, W, 3]`` or float ``[*, 3, H, W]`` in [0, 1].

    Examples:
        >>> to_uint8_frames(torch.ones(2, 3, 4, 4)).shape
        (2, 4, 4, 3)
    """
    t = torch.as_tensor(frames).detach().cpu()
    if t.ndim < 3:
        raise ValueError(
            f"frames must be uint8 [*, H, W, 3] or float [*, 3, H, W], got shape {tuple(t.shape)}"
        )
    if t.dtype == torch.uint8:
        if t.shape[-1] != 3:
            raise ValueError(f"uint8 frames must be [*, H, W, 3], got {tuple(t.shape)}")
        return t.numpy()
    if t.shape[-3] != 3:
        raise ValueError(f"float frames must be [*, 3, H, W], got {tuple(t.shape)}")
    return (t.float().clamp(0, 1) * 255).round().to(torch.uint8).movedim(-3, -1).numpy()


class PlanStripRecorder:
    """``on_step`` hook that records plan / teacher plan / real frame per macro-step.

    Args:
        policy: the evaluated policy whose plans are recorded (the student).
        decode: normalised latents ``[B, C, h, w]`` -> frames (e.g. the frame
            codec's ``decode``: float ``[B, 3, S, S]`` in [0, 1], or uint8
            ``[B, S, S, 3]``).

    Keyword Args:
        teacher_plan: ``td -> latents [B, F, C, h, w]`` (or ``[B, C, h, w]``),
            the teacher's plan for the same history; it gets a copy of the
            step's input (root) entries, noise included. ``None``: no teacher row.
        units: ``(seed, bank)`` pairs to record (default: the first ``max_units``
            units seen).
        max_units: cap when ``units`` is not given.
        plan_key: the student's plan in the step TensorDict.
        frame_key: the real frame after the chunk.

    Examples:
        >>> rec = PlanStripRecorder("opd", decode=lambda z: z[:, :3].sigmoid())
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"video_plan": torch.zeros(1, 1, 3, 4, 4),
        ...                  ("next", "pixels"): torch.zeros(1, 4, 4, 3, dtype=torch.uint8)}, [1])
        >>> rec(task="T", seed=0, bank=0, policy="opd", macro_step=0, td=td)
        >>> [r.shape for r in rec.strips[("T", 0, 0)].values()]
        [(1, 4, 4, 3), (1, 4, 4, 3)]
    """

    def __init__(
        self,
        policy: str,
        decode: Callable[[torch.Tensor], Any],
        *,
        teacher_plan: Callable[[TensorDictBase], torch.Tensor] | None = None,
        units: Sequence[tuple[int, Any]] | None = None,
        max_units: int = 3,
        plan_key: NestedKey = "video_plan",
        frame_key: NestedKey = ("next", "pixels"),
    ):
        self.policy = policy
        self.decode = decode
        self.teacher_plan = teacher_plan
        self.units = None if units is None else {(int(s), str(b)) for s, b in units}
        self.max_units = max_units
        self.plan_key = plan_key
        self.frame_key = frame_key
        self.strips: dict[tuple, dict[str, np.ndarray]] = {}

    def _wanted(self, key: tuple) -> bool:
        if key in self.strips:
            return True
        if self.units is not None:
            return (key[1], str(key[2])) in self.units
        return len(self.strips) < self.max_units

    def _decode_last(self, latents: torch.Tensor) -> np.ndarray:
        if latents.dim() == 5:  # [B, F, C, h, w]: the frame at the end of the chunk
            latents = latents[:, -1]
        with torch.no_grad():
            return to_uint8_frames(self.decode(latents))[:1]

    def __call__(self, *, task, seed, bank, policy, macro_step, td) -> None:
        if policy != self.policy:
            return
        key = (task, seed, bank)
        if not self._wanted(key):
            return
        if macro_step == 0:
            self.strips[key] = {}
        rows = self.strips.setdefault(key, {})
        new = {"student plan": self._decode_last(td.get(self.plan_key))}
        if self.teacher_plan is not None:
            with torch.no_grad():
                z_t = self.teacher_plan(td.exclude("next").clone())
            new["teacher plan"] = self._decode_last(z_t)
        new["real next frame"] = to_uint8_frames(td.get(self.frame_key))[:1]
        for name, frame in new.items():
            rows[name] = frame if name not in rows else np.concatenate([rows[name], frame])

    def save(self, directory: str | Path) -> list[Path]:
        """Write one PNG per recorded unit; returns the paths."""
        directory = Path(directory)
        paths = []
        for (task, seed, bank), rows in self.strips.items():
            name = f"plan_strip_{task}_seed{seed}_bank{bank}.png".replace("/", "_")
            paths.append(
                plot_plan_strip(
                    rows,
                    directory / name,
                    title=f"{task} | {self.policy} | scene seed {seed} | noise bank {bank}",
                )
            )
        return paths
