"""Resumable training loops: the whole loop state in one file, loaded without pickle.

A release trains its teacher for tens of thousands of steps; a run killed part-way
should continue where it stopped and end with exactly the weights an uninterrupted run
gives. :class:`LoopCheckpoint` stores everything the next step depends on: the loss
module's state (model, target networks), the optimiser and scheduler, the loop's
minibatch generator, the loss's own generator, the step and the loss curve so far. The
file is written atomically (a kill mid-write or a full disk leaves the previous
checkpoint; the error names the file) and read with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import glob
import io
from pathlib import Path
from typing import Any

import torch

from torchrl_wamopd.utils.io import atomic_write_bytes

__all__ = ["LoopCheckpoint"]


class LoopCheckpoint:
    """Save and restore a training loop every ``every`` steps at ``path``.

    Args:
        path: the checkpoint file.

    Keyword Args:
        every: steps between saves (>= 1).
        key: what the run depends on (e.g. its config); a file whose key differs
            belongs to another run and is ignored (and replaced at the next save).

    Examples:
        >>> import tempfile
        >>> net = torch.nn.Linear(2, 1)
        >>> opt = torch.optim.AdamW(net.parameters())
        >>> sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda i: 1.0)
        >>> gen = torch.Generator().manual_seed(0)
        >>> ckpt = LoopCheckpoint(Path(tempfile.mkdtemp()) / "loop.pt", every=2, key="run-a")
        >>> ckpt.restore(net, opt, sched, gen)  # nothing saved yet
        (0, [])
        >>> ckpt.maybe_save(2, net, opt, sched, gen, losses=[0.5, 0.4])
        True
        >>> LoopCheckpoint(ckpt.path, every=2, key="run-a").restore(net, opt, sched, gen)
        (2, [0.5, 0.4])
        >>> LoopCheckpoint(ckpt.path, every=2, key="run-b").restore(net, opt, sched, gen)
        (0, [])
    """

    def __init__(self, path: str | Path, *, every: int = 1000, key: str = ""):
        if isinstance(every, bool) or not isinstance(every, int) or every < 1:
            raise ValueError(f"LoopCheckpoint(every={every!r}): must be an int >= 1")
        self.path = Path(path)
        self.every = every
        self.key = str(key)

    def restore(self, module, opt, sched, gen, loss_generator=None) -> tuple[int, list[float]]:
        """Load the saved state into the given objects; returns ``(step, losses)``.

        ``(0, [])`` when there is no file or it belongs to another run. The temporary
        file of a save cut short by a kill (``SIGKILL`` mid-write) is removed: the
        checkpoint itself is the previous one, whole.

        Raises:
            ValueError: the file is torn or not a loop checkpoint (names the file).
        """
        pattern = f".{glob.escape(self.path.name)}.*.tmp"  # utils.io's temporary names
        for stale in self.path.parent.glob(pattern):
            stale.unlink(missing_ok=True)
        if not self.path.exists():
            return 0, []
        try:
            state = torch.load(self.path, weights_only=True)
        except Exception as exc:  # a torn or foreign file: say which
            raise ValueError(f"{self.path}: not a readable loop checkpoint ({exc})") from exc
        if not isinstance(state, dict) or "step" not in state:
            raise ValueError(f"{self.path}: not a loop checkpoint (no 'step' entry)")
        if state.get("key") != self.key:
            return 0, []
        from torchrl_wamopd.models._checkpoint import validate_state

        validate_state(module.state_dict(), state.get("module"), f"{self.path} module")
        module.load_state_dict(state["module"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        gen.set_state(state["generator"])
        if loss_generator is not None and "loss_generator" in state:
            loss_generator.set_state(state["loss_generator"])
        return int(state["step"]), [float(x) for x in state["losses"].tolist()]

    def maybe_save(self, step, module, opt, sched, gen, *, losses, loss_generator=None) -> bool:
        """Save after ``step`` steps when ``step`` is a multiple of ``every``."""
        if step % self.every:
            return False
        state: dict[str, Any] = {
            "key": self.key,
            "step": int(step),
            "module": module.state_dict(),
            "optimizer": opt.state_dict(),
            "scheduler": sched.state_dict(),
            "generator": gen.get_state(),
            "losses": torch.tensor(losses, dtype=torch.float64),
        }
        if loss_generator is not None:
            state["loss_generator"] = loss_generator.get_state()
        buf = io.BytesIO()  # in memory: a full disk then raises OSError naming the file
        torch.save(state, buf)
        atomic_write_bytes(self.path, buf.getbuffer())
        return True

    def remove(self) -> None:
        """Delete the file (the loop finished and its result is saved elsewhere)."""
        self.path.unlink(missing_ok=True)
