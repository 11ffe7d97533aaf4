"""Cheaper garbage collections for processes that build and rebuild ManiSkill scenes.

ManiSkill runs a full ``gc.collect()`` each time it clears a scene
(``BaseEnv._clear``): when an env is built, closed, or reconfigured, which the
paired evaluation does before every episode. A full collection walks every
object the collector tracks. Once torch, torchrl and ManiSkill are imported that
is about 450 000 objects, and on this project's 2-core CPU each such collection
took 0.33 s, more than the scene rebuild itself.

:func:`freeze_long_lived` imports the modules this package loads lazily, then
moves every object alive into the collector's permanent generation
(:func:`gc.freeze`). Later collections walk only the objects made afterwards, so
ManiSkill still frees each old scene at once, for a fraction of the cost. What is
frozen is never collected: modules, classes and functions, which live as long as
the process anyway. Call it at the start of a process, before building envs or
models. The ``wamopd`` commands, the evaluation worker processes and the test
suite do. It changes no result: only when unreachable objects are freed.
"""

from __future__ import annotations

import gc
import importlib

__all__ = ["LAZY_IMPORTS", "freeze_long_lived", "import_lazy"]

LAZY_IMPORTS = (
    "torch",
    "tensordict",
    "torchrl.envs",
    "torchrl.collectors",
    "torchrl.data",
    "torchrl.objectives",
    "torchrl.trainers",
    "gymnasium",
    "sapien",
    "mani_skill.envs",
    "peft",
    "safetensors.torch",
    "torchrl_wamopd.envs",
    "torchrl_wamopd.evaluation",
    "torchrl_wamopd.trainers",
    "torchrl_wamopd.workflows",
)
"""Modules imported before freezing: this package's own, and the dependencies it
imports inside functions (ManiSkill's task registry, peft)."""

_FROZEN = False


def import_lazy(imports: tuple[str, ...] = LAZY_IMPORTS) -> None:
    """Import ``imports`` (by default :data:`LAZY_IMPORTS`), so their objects exist now.

    Examples:
        >>> import_lazy(("json",))
    """
    for name in imports:
        importlib.import_module(name)


def freeze_long_lived(*, imports: tuple[str, ...] = LAZY_IMPORTS) -> int:
    """Import ``imports``, collect once, then freeze every live object; returns how many.

    Idempotent: a second call in the same process freezes nothing more and returns 0,
    so a library call cannot freeze a user's objects by surprise.

    Args:
        imports: modules to import first (their objects are frozen with the rest).

    Returns:
        The number of objects moved to the permanent generation by this call.

    Examples:
        >>> import gc
        >>> from torchrl_wamopd.utils.gc_freeze import freeze_long_lived
        >>> n = freeze_long_lived(imports=("json",))
        >>> gc.get_freeze_count() >= n >= 0
        True
        >>> freeze_long_lived()  # once per process
        0
    """
    global _FROZEN
    if _FROZEN:
        return 0
    import_lazy(imports)
    gc.collect()
    before = gc.get_freeze_count()
    gc.freeze()
    _FROZEN = True
    return gc.get_freeze_count() - before
