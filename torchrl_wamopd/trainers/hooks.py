"""TorchRL ``Trainer`` hook stages for a trainer that runs its own loop.

:class:`~torchrl_wamopd.trainers.OPDTrainer` reads its data from a plain source rather
than from a TorchRL collector, so it runs its own loop; :class:`TrainerHooks` gives that
loop the stages, names and call signatures of ``torchrl.trainers.Trainer.register_op``,
so a hook written for a TorchRL ``Trainer`` registers the same way.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from tensordict import TensorDictBase

__all__ = ["HOOK_STAGES", "TrainerHooks"]

#: stage -> what it is called with and what its return does: ``"transform"`` stages get
#: the batch and a returned TensorDict replaces it; ``"log"`` stages get the batch and a
#: returned mapping is logged; ``"call"`` stages get nothing.
HOOK_STAGES: dict[str, str] = {
    "setup": "call",
    "batch_process": "transform",
    "pre_steps_log": "log",
    "pre_optim_steps": "call",
    "pre_epoch_log": "log",
    "pre_epoch": "transform",
    "process_optim_batch": "transform",
    "post_optim": "call",
    "post_optim_log": "log",
    "post_epoch_log": "log",
    "post_epoch": "call",
    "post_optim_complete_log": "log",
    "post_steps": "call",
    "post_steps_log": "log",
    "shutdown": "call",
}

#: TorchRL stages that run only without an optimisation stepper (they sit around the loss
#: and the optimiser step, which the stepper owns here).
_STEPPER_STAGES = ("post_loss", "process_loss", "optimizer")


class TrainerHooks:
    """Hooks registered by stage, run in the order they were registered.

    The stages are those of ``torchrl.trainers.Trainer.register_op``
    (:data:`HOOK_STAGES`). ``post_loss``, ``process_loss`` and ``optimizer`` are refused:
    they wrap a loss and an optimiser step that an optimisation stepper owns.

    Keyword Args:
        log: called with each mapping a ``"log"`` stage's hook returns (``None``: dropped).

    Examples:
        >>> from tensordict import TensorDict
        >>> hooks = TrainerHooks(log=print)
        >>> hooks.register("batch_process", lambda td: td.set("seen", td["x"] + 1))
        >>> hooks.register("post_optim_log", lambda td: {"minibatch": td.numel()})
        >>> batch = hooks.transform("batch_process", TensorDict({"x": [1.0, 2.0, 3.0]}, [3]))
        >>> batch["seen"].tolist()
        [2.0, 3.0, 4.0]
        >>> def minibatches(td):  # one epoch: each element once, then StopIteration
        ...     return (td[i : i + 2] for i in range(0, td.numel(), 2))
        >>> hooks.register("pre_epoch", lambda td: td.set_non_tensor("it", minibatches(td)))
        >>> hooks.register("process_optim_batch", lambda td: next(td.get_non_tensor("it")))
        >>> hooks.register("post_optim_complete_log",
        ...                lambda steps, mean: {"steps": steps, "loss": float(mean["loss"])})
        >>> step = lambda sub: TensorDict({"loss": sub["x"].mean()}, [])  # an optimiser step
        >>> hooks.optim_steps(batch, num_epochs=1, step=step)
        {'minibatch': 2}
        {'minibatch': 1}
        {'steps': 2, 'loss': 2.25}
        2
        >>> hooks.register("optimizer", print)
        Traceback (most recent call last):
          ...
        ValueError: hook stage 'optimizer' runs only without an optimisation stepper ...
    """

    def __init__(self, *, log: Callable[[dict[str, Any]], None] | None = None):
        self._ops: dict[str, list[tuple[Callable, dict[str, Any]]]] = {s: [] for s in HOOK_STAGES}
        self.modules: dict[str, Any] = {}
        self._log = log

    def register(self, dest: str, op: Callable, **kwargs) -> None:
        """Call ``op`` (with ``kwargs``) at stage ``dest``, after the hooks already there.

        Raises:
            ValueError: ``dest`` is no stage (the message lists them), or a stage that
                needs the trainer's own loss / optimiser step.
            TypeError: ``op`` is not callable.
        """
        if dest in _STEPPER_STAGES:
            raise ValueError(
                f"hook stage {dest!r} runs only without an optimisation stepper (TorchRL "
                "Trainer); the step here is the trainer's OptimizationStepper: use "
                "'post_optim' or 'post_optim_log'"
            )
        if dest not in HOOK_STAGES:
            raise ValueError(f"unknown hook stage {dest!r}; stages: {', '.join(HOOK_STAGES)}")
        if not callable(op):
            raise TypeError(f"the {dest!r} hook must be callable, got {op!r}")
        self._ops[dest].append((op, kwargs))

    def register_module(self, name: str, module: Any) -> None:
        """Keep ``module`` under ``name`` (what a TorchRL ``TrainerHookBase.register`` does).

        Raises:
            RuntimeError: a module is already registered under ``name``.
        """
        if name in self.modules:
            raise RuntimeError(f"a module is already registered under {name!r}")
        self.modules[name] = module

    def call(self, dest: str, *args) -> None:
        """Run the hooks of a ``"call"`` stage."""
        for op, kwargs in self._ops[dest]:
            op(*args, **kwargs)

    def transform(self, dest: str, batch: TensorDictBase) -> TensorDictBase:
        """Run a ``"transform"`` stage: each hook gets the batch; a TensorDict it returns
        is the batch the next hook (and the loop) gets. ``StopIteration`` propagates."""
        for op, kwargs in self._ops[dest]:
            out = op(batch, **kwargs)
            if isinstance(out, TensorDictBase):
                batch = out
        return batch

    def log(self, dest: str, *args) -> None:
        """Run a ``"log"`` stage; each mapping a hook returns goes to ``log``."""
        for op, kwargs in self._ops[dest]:
            out = op(*args, **kwargs)
            if out is not None and self._log is not None:
                self._log(dict(out))

    def optim_steps(
        self,
        batch: TensorDictBase,
        *,
        num_epochs: int,
        step: Callable[[TensorDictBase], TensorDictBase],
        optim_steps: Callable[[], int] | None = None,
    ) -> int:
        """``num_epochs`` epochs of optimiser steps on ``batch``, through the stages of
        ``torchrl.trainers.Trainer.optim_steps``.

        Each epoch runs ``pre_epoch_log`` and ``pre_epoch`` on ``batch``, then
        ``process_optim_batch`` on the ``pre_epoch`` result for each minibatch until a
        hook raises ``StopIteration``; ``step(minibatch)`` (detached losses) is followed
        by ``post_optim`` and ``post_optim_log(minibatch)``; ``post_epoch_log`` and
        ``post_epoch`` close the epoch. ``post_optim_complete_log`` gets the step count
        (``optim_steps()``, default: the steps run here) and the mean of the losses.

        Returns:
            The number of optimiser steps run.
        """
        self.call("pre_optim_steps")
        losses: list[TensorDictBase] = []
        for _ in range(num_epochs):
            self.log("pre_epoch_log", batch)
            epoch_batch = self.transform("pre_epoch", batch)
            while True:
                try:
                    sub_batch = self.transform("process_optim_batch", epoch_batch)
                except StopIteration:
                    break
                losses.append(step(sub_batch))
                self.call("post_optim")
                self.log("post_optim_log", sub_batch)
            self.log("post_epoch_log", batch)
            self.call("post_epoch")
        if losses and self._ops["post_optim_complete_log"]:
            count = len(losses) if optim_steps is None else optim_steps()
            self.log("post_optim_complete_log", count, torch.stack(losses).mean(0))
        return len(losses)
