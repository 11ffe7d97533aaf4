"""torchrl_wamopd.trainers: the OPD trainer (TorchRL Trainer + hooks) and the release pipeline."""

from torchrl_wamopd.trainers.config import (
    CONTEXT_SOURCES,
    DEFAULT_RECIPE,
    OPD_RECIPES,
    OPDConfig,
    beta_at,
    extends_rounds,
    opd_recipe,
)
from torchrl_wamopd.trainers.mixing import BetaMixingPolicy
from torchrl_wamopd.trainers.opd import OPDOptimizationStepper, OPDTrainer, make_logger
from torchrl_wamopd.trainers.opd_demos import DemoContextSource
from torchrl_wamopd.trainers.release import ReleaseConfig, load_released, release

__all__ = [
    "CONTEXT_SOURCES",
    "DEFAULT_RECIPE",
    "DemoContextSource",
    "OPD_RECIPES",
    "BetaMixingPolicy",
    "OPDConfig",
    "OPDOptimizationStepper",
    "OPDTrainer",
    "ReleaseConfig",
    "beta_at",
    "extends_rounds",
    "load_released",
    "make_logger",
    "opd_recipe",
    "release",
]
