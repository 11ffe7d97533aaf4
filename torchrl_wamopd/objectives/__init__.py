"""torchrl_wamopd.objectives: LossModules for WAM pretraining, consistency distillation and OPD."""

from torchrl_wamopd.objectives.consistency import WAMConsistencyLoss
from torchrl_wamopd.objectives.flow_matching import WAMFlowMatchingLoss
from torchrl_wamopd.objectives.opd import OPDLoss, gradient_interaction

__all__ = ["OPDLoss", "WAMConsistencyLoss", "WAMFlowMatchingLoss", "gradient_interaction"]
