"""What the WAM losses share that needs no tensors: key names, penalty names, coefficients.

Torch-free, so configs that name a loss's options (``OPDConfig.penalty``) import without
torch; the tensor helpers and the ``WAMLoss`` base class are in
``torchrl_wamopd.objectives._wam_loss``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from tensordict.utils import NestedKey

PENALTIES = ("pseudo_huber", "huber", "l2")


@dataclass
class ContextKeys:
    """The keys of a WAM context every loss reads (each loss's ``_AcceptedKeys`` adds its own).

    Attributes:
        hist_latents, hist_actions, hist_mask: the history window.
        proprio, task_cond: robot state and task conditioning (read when the model has them).
        collector_mask: ``[B]`` padding mask (optional, True = real).
        action_mask: ``[H]`` / ``[B, H]`` real-action mask (optional).
    """

    hist_latents: NestedKey = ("history", "latents")
    hist_actions: NestedKey = ("history", "actions")
    hist_mask: NestedKey = ("history", "mask")
    proprio: NestedKey = "proprio"
    task_cond: NestedKey = "task_cond"
    collector_mask: NestedKey = ("collector", "mask")
    action_mask: NestedKey = "action_mask"


# the coefficients every WAM loss registers as buffers, assignable as plain floats
# (``loss.video_coeff = 0.5`` copies in place: TorchRL's schedulable-buffer protocol)
COEFF_BUFFERS = frozenset({"video_coeff", "action_coeff", "flow_coeff"})


_OPTIONAL_MASKS = frozenset({"collector_mask", "action_mask"})


def required_in_keys(keys, optional: frozenset[str], model) -> list[NestedKey]:
    """The keys a loss must find: every ``_AcceptedKeys`` field less ``optional``.

    The masks of :class:`ContextKeys` are always optional.

    ``proprio`` / ``task_cond`` are required only when ``model`` has them (a
    ``WAMConfig`` with ``proprio_dim`` / ``task_cond_dim`` > 0), so ``in_keys``
    follows both ``set_keys`` renames and the model.
    """
    c = model.config
    skip = optional | _OPTIONAL_MASKS
    if c.proprio_dim == 0:
        skip |= {"proprio"}
    if c.task_cond_dim == 0:
        skip |= {"task_cond"}
    return [getattr(keys, f.name) for f in fields(keys) if f.name not in skip]
