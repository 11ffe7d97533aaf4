"""The data source an :class:`~torchrl_wamopd.trainers.OPDTrainer` hands its TorchRL
``Trainer`` as collector, and the record of a run extended by more rounds."""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING

from tensordict import TensorDict

from torchrl_wamopd.utils.io import atomic_write_json, read_json

if TYPE_CHECKING:
    from torchrl_wamopd.trainers.opd import OPDTrainer

__all__ = ["CONTEXT_KEYS", "OPDSource", "record_extension"]

#: Entries of a collected context that OPD keeps (everything the student, the teacher
#: and the diagnostics read); pixels and the "next" sub-TensorDict are dropped.
CONTEXT_KEYS = (
    ("history", "latents"),
    ("history", "actions"),
    ("history", "mask"),
    "proprio",
    "task_cond",
    "video_plan",
    "action_chunk",
    ("noise", "video"),
    ("noise", "action"),
    "scene_seed",
    "macro_step",
)


class OPDSource:
    """The trainer's data source: one item per outer iteration (epoch or round).

    A fresh item (``batch["fresh"]``) holds newly collected student contexts; a reused
    one (later epochs of a fixed package) is an empty marker: the data is in the buffer.
    """

    init_random_frames = 0

    def __init__(self, trainer: OPDTrainer):
        self._trainer = trainer

    def __iter__(self):
        t = self._trainer
        while t.iteration < min(t.config.iterations, t.stop_after):
            fresh = t.config.mode == "iterative" or len(t.replay_buffer) == 0
            if fresh:
                batch = t.collect(t.iteration)
            else:
                batch = TensorDict({}, batch_size=[t.config.contexts])
            batch.set_non_tensor("fresh", fresh)
            yield batch

    # The Trainer treats its collector as a TorchRL collector; these are all it needs.
    def shutdown(self, *args, **kwargs) -> None:
        return None

    def set_seed(self, seed: int, static_seed: bool = False) -> int:
        return seed

    def update_policy_weights_(self, *args, **kwargs) -> None:
        return None

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state_dict: dict) -> None:
        return None


def record_extension(out_dir: Path, old: int, new: int) -> None:
    """Append the extension to ``out_dir/extensions.json`` (what ``config.json`` no longer says)."""
    path = out_dir / "extensions.json"
    done = read_json(path) if path.exists() else []
    done.append({"from_rounds": old, "to_rounds": new, "time": time.strftime("%Y-%m-%d %H:%M:%S")})
    atomic_write_json(path, done)
