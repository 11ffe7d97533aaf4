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

import io
import shutil
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase

from torchrl_wamopd.modules import WorldActionModel, load_lora_adapters, save_lora_adapters
from torchrl_wamopd.trainers.config import OPDConfig, resumable
from torchrl_wamopd.trainers.opd_ema import TRAIN_ADAPTERS, AdapterEMA
from torchrl_wamopd.utils.io import atomic_dir, atomic_write_bytes, atomic_write_json, read_json

__all__ = ["OPDCheckpointer", "Restored", "record_extension", "store_config"]

#: The file in ``checkpoints/`` naming the last complete checkpoint (written last).
_POINTER = "latest.json"
_STATE_KEYS = ("iteration", "optim_steps", "collected_frames", "env_steps", "epoch_counter",
               "stepper", "history")  # fmt: skip


@dataclass
class Restored:
    """What :meth:`OPDCheckpointer.restore` read back for the trainer.

    Attributes:
        path: the checkpoint folder.
        state: its ``state.json`` (the trainer's counters and history).
        calibration: its labelled calibration set (``None``: none was stored).
    """

    path: Path
    state: dict
    calibration: TensorDictBase | None


class OPDCheckpointer:
    """Writes and restores :class:`~torchrl_wamopd.trainers.OPDTrainer`'s checkpoints.

    The checkpointer owns what it saves of the run's learning state (the student's
    adapters, the adapter average, the optimiser, the global torch RNG and the replay
    buffer) and the bookkeeping of which buffer parts are on disk; the trainer hands it
    its counters at each :meth:`save` and gets them back from :meth:`restore`.

    Layout: ``iter_XXX/{adapters.safetensors, optimizer.pt, rng.pt, state.json}`` and
    ``buffer/`` (the contexts added since the previous checkpoint; ``state.json`` lists
    the parts of the whole buffer), each built in a temporary folder and renamed into
    place, then ``latest.json`` names it. An unreadable checkpoint is reported with its
    file and skipped for the one before.

    Args:
        root: the ``checkpoints/`` folder.

    Keyword Args:
        config: the run's :class:`~torchrl_wamopd.trainers.OPDConfig` (stored with each
            checkpoint; a checkpoint of another config is never restored).
        student: the student whose LoRA adapters are saved.
        optimizer: the adapters' optimiser.
        replay_buffer: the labelled contexts.
        ema: the adapter moving average (``None``: none).
    """

    def __init__(
        self,
        root: str | Path,
        *,
        config: OPDConfig,
        student: WorldActionModel,
        optimizer: torch.optim.Optimizer,
        replay_buffer,
        ema: AdapterEMA | None = None,
    ):
        self.root = Path(root)
        self.config = config
        self.student, self.optimizer, self.replay_buffer = student, optimizer, replay_buffer
        self.ema = ema
        # what the last checkpoint stored: the buffer parts, how many contexts they hold
        # and the calibration set's folder (each checkpoint adds only what is new)
        self._buffer_parts: list[str] = []
        self._saved_len = 0
        self._calibration_part: str | None = None

    def adapters_path(self, iteration: int) -> Path:
        """The policy adapters of ``iteration`` (0: the released student's, ``start/``)."""
        if iteration == 0:
            return self.root / "start" / "adapters.safetensors"
        return self.root / f"iter_{iteration:03d}" / "adapters.safetensors"

    def buffer_emptied(self) -> None:
        """The replay buffer was emptied: the next checkpoint stores it from scratch."""
        self._buffer_parts, self._saved_len = [], 0

    def save(self, iteration: int, *, state: dict, calibration: TensorDictBase | None) -> Path:
        """Write adapters, optimiser, RNG state, buffer and ``state`` for ``iteration``.

        The checkpoint is built in a temporary folder and renamed to
        ``iter_XXX`` (atomic), then ``latest.json`` is pointed at it: a crash at any
        point leaves the previous checkpoint whole and in use.

        Args:
            iteration: the iteration just completed.

        Keyword Args:
            state: the trainer's counters and history (JSON data), stored in ``state.json``.
            calibration: the labelled calibration set (stored once, then referenced).
        """
        d = self.root / f"iter_{iteration:03d}"
        with atomic_dir(d) as tmp:
            save_lora_adapters(self.student, tmp / "adapters.safetensors")  # the policy
            if self.ema is not None:  # and the raw adapters the optimiser goes on from
                self.ema.save_raw(tmp / TRAIN_ADAPTERS)
            for name, obj in (("optimizer.pt", self.optimizer.state_dict()),
                              ("rng.pt", {"torch": torch.get_rng_state()})):  # fmt: skip
                buf = io.BytesIO()  # in memory: a full disk then raises OSError naming the file
                torch.save(obj, buf)
                atomic_write_bytes(tmp / name, buf.getbuffer())
            # Buffer and calibration set as memory-mapped TensorDicts (JSON + raw arrays, no
            # pickle), never a shared folder rewritten in place: each checkpoint stores the
            # contexts added since the previous one and lists the parts that make its buffer.
            n = len(self.replay_buffer)
            parts = list(self._buffer_parts)
            if n > self._saved_len:
                self.replay_buffer.storage[self._saved_len : n].memmap(tmp / "buffer")
                parts.append(f"{d.name}/buffer")
            calibration_part = self._calibration_part
            if calibration is not None and calibration_part is None:
                calibration.memmap(tmp / "calibration")
                calibration_part = f"{d.name}/calibration"
            full = {
                "iteration": iteration,
                **state,
                "ema_updates": None if self.ema is None else self.ema.updates,
                "buffer_size": n,
                "buffer_parts": parts,
                "calibration": calibration_part,
                "config": self.config.to_dict(),
            }
            atomic_write_json(tmp / "state.json", full)
        atomic_write_json(self.root / _POINTER, {"iteration": iteration, "path": d.name})
        self._buffer_parts, self._saved_len = parts, n
        self._calibration_part = calibration_part
        return d

    def restore(self) -> Restored | None:
        """Load the last usable checkpoint into the student, the adapter average, the
        optimiser, the RNG and the (empty) replay buffer.

        Candidates are tried newest first (the pointer's, then every complete one); an
        unusable one is reported with its file and skipped for the one before.

        Returns:
            What the trainer restores itself from, or ``None`` when no checkpoint is usable.
        """
        # folders of a checkpoint that was being written when the last run was killed
        for tmp in self.root.glob(".iter_*"):
            shutil.rmtree(tmp, ignore_errors=True)
        errors = []
        for d in self._candidates():
            try:
                state, data, calibration = self._read(d)
            except (FileNotFoundError, ValueError) as err:
                errors.append(str(err))
                continue
            if errors:
                warnings.warn(
                    f"skipped unusable checkpoint(s): {errors}; resuming from {d}", stacklevel=3
                )
            self._load(d, state, data)
            return Restored(d, state, calibration)
        if errors:
            warnings.warn(
                f"no usable checkpoint in {self.root} ({errors}); starting afresh", stacklevel=3
            )
        return None

    def _candidates(self) -> list[Path]:
        """Checkpoint folders to try, newest first: the pointer's, then every complete one."""
        root = self.root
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
                    stacklevel=4,
                )
            else:
                done = [target] + [p for p in done if p != target]
        return done

    def _read(self, d: Path) -> tuple[dict, TensorDictBase, TensorDictBase | None]:
        """State, buffer and calibration set of checkpoint ``d``, checked against this run.

        Nothing is loaded here; errors name the file.
        """
        path = d / "state.json"
        state = read_json(path, what="checkpoint state")
        if not isinstance(state, dict):
            raise ValueError(f"checkpoint state {path} must hold a JSON object")
        missing = [k for k in _STATE_KEYS if k not in state]
        if missing:
            raise ValueError(f"checkpoint state {path} lacks {missing}")
        stored = state.get("config")
        if stored is not None and not resumable(OPDConfig.from_dict(stored), self.config):
            raise ValueError(f"checkpoint {d} was written by another config")
        needed = ("adapters.safetensors", "optimizer.pt", "rng.pt")
        for f in needed + ((TRAIN_ADAPTERS,) if self.ema is not None else ()):
            if not (d / f).is_file():
                raise ValueError(f"checkpoint {d} lacks {f}")
        parts = state.get("buffer_parts")
        if parts is None:  # checkpoints of version <= 0.1.0 kept one shared buffer folder
            folders = [d / "buffer" if (d / "buffer").exists() else self.root.parent / "buffer"]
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
        """A buffer part named in a ``state.json``: ``iter_XXX/buffer`` inside the root."""
        parts = Path(str(name)).parts
        if len(parts) != 2 or not parts[0].startswith("iter_") or ".." in parts:
            raise ValueError(f"checkpoint state {path} names a bad buffer part {name!r}")
        return self.root / name

    def _load(self, d: Path, state: dict, data: TensorDictBase | None) -> None:
        from torchrl_wamopd.models._checkpoint import load_torch_file

        # both torch files are read and checked before anything in memory changes
        optim = load_torch_file(d / "optimizer.pt", what="optimizer state")
        rng = load_torch_file(d / "rng.pt", what="RNG state")
        if not isinstance(rng, dict) or not isinstance(rng.get("torch"), torch.Tensor):
            raise ValueError(f"RNG state {str(d / 'rng.pt')!r} holds no 'torch' generator state")
        load_lora_adapters(self.student, d / "adapters.safetensors")
        if self.ema is not None:  # the file above is the average; the raw adapters are here
            self.ema.load(d / TRAIN_ADAPTERS, updates=int(state.get("ema_updates") or 0))
        self.optimizer.load_state_dict(optim)
        torch.set_rng_state(rng["torch"])
        # Stored contexts carry their labels: the labeller passes them through unchanged.
        if data is not None:
            self.replay_buffer.extend(data)
        legacy = "buffer_parts" not in state  # the next checkpoint then stores everything
        self._buffer_parts = [] if legacy else list(state["buffer_parts"])
        self._saved_len = 0 if legacy else int(state["buffer_size"])
        self._calibration_part = None if legacy else state.get("calibration")


def store_config(out_dir: Path, config: OPDConfig, *, resume: bool) -> None:
    """Write ``out_dir/config.json``; resuming, first check ``config`` against the stored one.

    A resume may change the collector backend (it changes how contexts are collected, not
    which); ``config.json`` then holds the new one and ``extensions.json`` records the change.

    Raises:
        ValueError: resuming with a config :func:`~torchrl_wamopd.trainers.resumable`
            refuses; the message lists the fields that differ. Nothing is written then.
    """
    cfg_path = out_dir / "config.json"
    if resume and cfg_path.exists():
        stored = OPDConfig.load(cfg_path)
        if not resumable(stored, config):
            now = config.flat_dict()
            diff = {k: (v, now[k]) for k, v in stored.flat_dict().items() if now[k] != v}
            raise ValueError(
                f"cannot resume {out_dir}: config differs from the stored one {diff}"
                " (only more rounds of an iterative run whose beta schedule does not"
                " depend on the round count may be added; the collector backend may change)"
            )
        if config.rounds != stored.rounds:
            record_extension(out_dir, {"from_rounds": stored.rounds, "to_rounds": config.rounds})
        a, b = stored.collect.collector_backend, config.collect.collector_backend
        if a != b:
            record_extension(out_dir, {"collector_backend": [a, b]})
    config.save(cfg_path)


def record_extension(out_dir: Path, change: dict) -> None:
    """Append ``change`` to ``out_dir/extensions.json`` (what ``config.json`` no longer says)."""
    path = out_dir / "extensions.json"
    done = read_json(path) if path.exists() else []
    done.append({**change, "time": time.strftime("%Y-%m-%d %H:%M:%S")})
    atomic_write_json(path, done)
