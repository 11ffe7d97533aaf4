"""Atomic per-iteration checkpoints of :class:`OPDTrainer` and resuming from them.

Each iteration writes ``checkpoints/iter_XXX/{adapters.safetensors, optimizer.pt,
rng.pt, state.json}`` (and ``train_adapters.safetensors``, the raw adapters, when the
policy is their moving average) plus ``buffer/`` (the contexts added since the previous
checkpoint; ``state.json`` lists the parts that make the whole buffer), built in a
temporary folder and renamed into place; then ``checkpoints/latest.json`` names it.
A crash at any point leaves the previous checkpoint whole and in use. Nothing is
pickled: tensors are safetensors / memory-mapped TensorDicts and ``torch.load`` runs
with ``weights_only=True``.
"""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase

from torchrl_wamopd.modules import load_lora_adapters, save_lora_adapters
from torchrl_wamopd.trainers.config import OPDConfig, extends_rounds
from torchrl_wamopd.trainers.opd_ema import TRAIN_ADAPTERS
from torchrl_wamopd.utils.io import atomic_dir, atomic_write_json, read_json

__all__ = ["CheckpointMixin"]

#: The file in ``checkpoints/`` naming the last complete checkpoint (written last).
_POINTER = "latest.json"
_STATE_KEYS = ("iteration", "optim_steps", "collected_frames", "env_steps", "epoch_counter",
               "stepper", "history")  # fmt: skip


class CheckpointMixin:
    """Checkpoint writing and resuming for :class:`OPDTrainer` (needs its attributes)."""

    @property
    def checkpoint_dir(self) -> Path:
        return self.out_dir / "checkpoints"

    def save_checkpoint(self) -> Path:
        """Write adapters, optimiser, RNG state, buffer and counters for this iteration.

        The checkpoint is built in a temporary folder and renamed to
        ``checkpoints/iter_XXX`` (atomic), then ``checkpoints/latest.json`` is pointed
        at it: a crash at any point leaves the previous checkpoint whole and in use.
        """
        d = self.checkpoint_dir / f"iter_{self.iteration:03d}"
        with atomic_dir(d) as tmp:
            save_lora_adapters(self.student, tmp / "adapters.safetensors")  # the policy
            if self.ema is not None:  # and the raw adapters the optimiser goes on from
                self.ema.save_raw(tmp / TRAIN_ADAPTERS)
            torch.save(self.optimizer.state_dict(), tmp / "optimizer.pt")
            torch.save({"torch": torch.get_rng_state()}, tmp / "rng.pt")
            # Buffer and calibration set as memory-mapped TensorDicts (JSON + raw arrays, no
            # pickle), never a shared folder rewritten in place: each checkpoint stores the
            # contexts added since the previous one and lists the parts that make its buffer.
            n = len(self.replay_buffer)
            parts = list(self._buffer_parts)
            if n > self._saved_len:
                self.replay_buffer.storage[self._saved_len : n].memmap(tmp / "buffer")
                parts.append(f"{d.name}/buffer")
            calibration = self._calibration_part
            if self.calibration is not None and calibration is None:
                self.calibration.memmap(tmp / "calibration")
                calibration = f"{d.name}/calibration"
            state = {
                "iteration": self.iteration,
                "optim_steps": int(self.stepper.steps),
                "collected_frames": int(self.collected_frames),
                "env_steps": int(self.env_steps),
                "screen_env_steps": int(self.screen_env_steps),
                "epoch_counter": self._epoch,
                "stepper": self.stepper.state_dict(),
                "ema_updates": None if self.ema is None else self.ema.updates,
                "history": self.history,
                "buffer_size": n,
                "buffer_parts": parts,
                "calibration": calibration,
                "config": self.config.to_dict(),
            }
            atomic_write_json(tmp / "state.json", state)
        atomic_write_json(
            self.checkpoint_dir / _POINTER, {"iteration": self.iteration, "path": d.name}
        )
        self._buffer_parts, self._saved_len, self._calibration_part = parts, n, calibration
        return d

    def _checkpoint_candidates(self) -> list[Path]:
        """Checkpoint folders to try, newest first: the pointer's, then every complete one."""
        root = self.checkpoint_dir
        done = sorted(
            (p for p in root.glob("iter_*") if (p / "state.json").is_file()), reverse=True
        )
        pointer = root / _POINTER
        if pointer.exists():
            try:
                target = root / str(read_json(pointer, what="checkpoint pointer")["path"])
            except (ValueError, KeyError, TypeError) as err:
                warnings.warn(
                    f"{pointer} is unreadable ({err}); using the newest complete checkpoint",
                    stacklevel=3,
                )
            else:
                done = [target] + [p for p in done if p != target]
        return done

    def _read_checkpoint(self, d: Path) -> tuple[dict, TensorDictBase, TensorDictBase | None]:
        """State, buffer and calibration set of checkpoint ``d``, checked against this run.

        Nothing of the trainer changes here; errors name the file.
        """
        path = d / "state.json"
        state = read_json(path, what="checkpoint state")
        if not isinstance(state, dict):
            raise ValueError(f"checkpoint state {path} must hold a JSON object")
        missing = [k for k in _STATE_KEYS if k not in state]
        if missing:
            raise ValueError(f"checkpoint state {path} lacks {missing}")
        stored = state.get("config")
        if (
            stored is not None
            and stored != self.config.to_dict()
            and not extends_rounds(OPDConfig.from_dict(stored), self.config)
        ):
            raise ValueError(f"checkpoint {d} was written by another config")
        needed = ("adapters.safetensors", "optimizer.pt", "rng.pt")
        for f in needed + ((TRAIN_ADAPTERS,) if self.ema is not None else ()):
            if not (d / f).is_file():
                raise ValueError(f"checkpoint {d} lacks {f}")
        parts = state.get("buffer_parts")
        if parts is None:  # checkpoints of version <= 0.1.0 kept one shared buffer folder
            folders = [d / "buffer" if (d / "buffer").exists() else self.out_dir / "buffer"]
            cal = d / "calibration"
        else:
            folders = [self._part(p, path) for p in parts]
            cal = state.get("calibration")
            cal = None if cal is None else self._part(cal, path)
        try:
            loaded = [TensorDict.load_memmap(f) for f in folders]
            data = torch.cat(loaded).clone() if loaded else None
            calibration = None
            if cal is not None and cal.exists():
                calibration = TensorDict.load_memmap(cal).clone()
            elif parts is not None and cal is not None:
                raise FileNotFoundError(f"no calibration set {cal}")
        except Exception as err:  # tensordict raises several types for a broken folder
            raise ValueError(f"checkpoint {d}: cannot read its buffer {folders}: {err}") from err
        got = 0 if data is None else data.shape[0]
        size = state.get("buffer_size", got)
        if got != size:
            raise ValueError(f"checkpoint {d}: its buffer holds {got} contexts, {path} says {size}")
        return state, data, calibration

    def _part(self, name: str, path: Path) -> Path:
        """A buffer part named in a ``state.json``: ``iter_XXX/buffer`` inside ``checkpoints/``."""
        parts = Path(str(name)).parts
        if len(parts) != 2 or not parts[0].startswith("iter_") or ".." in parts:
            raise ValueError(f"checkpoint state {path} names a bad buffer part {name!r}")
        return self.checkpoint_dir / name

    def _resume(self) -> None:
        # folders of a checkpoint that was being written when the last run was killed
        for tmp in self.checkpoint_dir.glob(".iter_*"):
            shutil.rmtree(tmp, ignore_errors=True)
        errors = []
        for d in self._checkpoint_candidates():
            try:
                state, data, calibration = self._read_checkpoint(d)
            except (FileNotFoundError, ValueError) as err:
                errors.append(str(err))
                continue
            if errors:
                warnings.warn(
                    f"skipped unusable checkpoint(s): {errors}; resuming from {d}", stacklevel=3
                )
            self._load_checkpoint(d, state, data, calibration)
            return
        if errors:
            warnings.warn(
                f"no usable checkpoint in {self.checkpoint_dir} ({errors}); starting afresh",
                stacklevel=3,
            )

    def _load_checkpoint(self, d: Path, state: dict, data, calibration) -> None:
        load_lora_adapters(self.student, d / "adapters.safetensors")
        if self.ema is not None:  # the file above is the average; the raw adapters are here
            self.ema.load(d / TRAIN_ADAPTERS, updates=int(state.get("ema_updates") or 0))
        self.optimizer.load_state_dict(torch.load(d / "optimizer.pt", weights_only=True))
        torch.set_rng_state(torch.load(d / "rng.pt", weights_only=True)["torch"])
        # Stored contexts carry their labels: the labeller passes them through unchanged.
        if data is not None:
            self.replay_buffer.extend(data)
        self.calibration = calibration
        legacy = "buffer_parts" not in state  # the next checkpoint then stores everything
        self._buffer_parts = [] if legacy else list(state["buffer_parts"])
        self._saved_len = 0 if legacy else int(state["buffer_size"])
        self._calibration_part = None if legacy else state.get("calibration")
        self.iteration = state["iteration"]
        self._optim_count = state["optim_steps"]
        self.collected_frames = state["collected_frames"]
        self.env_steps = state["env_steps"]
        self.screen_env_steps = int(state.get("screen_env_steps", 0))
        self._epoch = state["epoch_counter"]
        self.stepper.load_state_dict(state["stepper"])
        self.history = state["history"]
        # a crash between the checkpoint and the selection left selected/ one step behind
        self._write_selection()
