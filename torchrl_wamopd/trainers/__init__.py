"""torchrl_wamopd.trainers: the OPD trainer (TorchRL Trainer hook stages) and the release pipeline.

Names load on first use (:func:`~torchrl_wamopd.utils.lazy.lazy_exports`): the config
modules import without torch, so the command line can read them quickly.
"""

from torchrl_wamopd.utils.lazy import lazy_exports

lazy_exports(
    __name__,
    {
        "torchrl_wamopd.trainers.config": (
            "CONTEXT_SOURCES",
            "DEFAULT_RECIPE",
            "OPD_RECIPES",
            "OPDConfig",
            "beta_at",
            "extends_rounds",
            "opd_recipe",
            "resumable",
        ),
        "torchrl_wamopd.trainers.mixing": ("BetaMixingPolicy",),
        "torchrl_wamopd.trainers.opd": ("OPDOptimizationStepper", "OPDTrainer", "make_logger"),
        "torchrl_wamopd.trainers.opd_demos": ("DemoContextSource",),
        "torchrl_wamopd.trainers.opd_distributed": ("DistributedOPDStepper", "OPDDistributed"),
        "torchrl_wamopd.trainers.release": ("load_released", "release"),
        "torchrl_wamopd.trainers.release_config": ("ReleaseConfig",),
    },
)

__all__ = [
    "CONTEXT_SOURCES",
    "DEFAULT_RECIPE",
    "DemoContextSource",
    "DistributedOPDStepper",
    "OPD_RECIPES",
    "BetaMixingPolicy",
    "OPDConfig",
    "OPDDistributed",
    "OPDOptimizationStepper",
    "OPDTrainer",
    "ReleaseConfig",
    "beta_at",
    "extends_rounds",
    "load_released",
    "make_logger",
    "opd_recipe",
    "release",
    "resumable",
]
