"""torchrl_wamopd.objectives: LossModules for WAM pretraining, consistency distillation and OPD.

Names load on first use (:func:`~torchrl_wamopd.utils.lazy.lazy_exports`), so the
configs that name a loss's options (``objectives._common``) import without torch.
"""

from torchrl_wamopd.utils.lazy import lazy_exports

lazy_exports(
    __name__,
    {
        "torchrl_wamopd.objectives.consistency": ("WAMConsistencyLoss",),
        "torchrl_wamopd.objectives.flow_matching": ("WAMFlowMatchingLoss",),
        "torchrl_wamopd.objectives.opd": ("OPDLoss", "gradient_interaction"),
    },
)

__all__ = ["OPDLoss", "WAMConsistencyLoss", "WAMFlowMatchingLoss", "gradient_interaction"]
