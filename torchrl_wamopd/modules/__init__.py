"""torchrl_wamopd.modules: TensorDict wrappers (WorldActionModel, WAMPolicy), noise, JointLoRA."""

from torchrl_wamopd.modules.lora import (
    adapter_file_hparams,
    apply_joint_lora,
    has_lora,
    load_lora_adapters,
    lora_parameters,
    lora_state_dict,
    merge_lora,
    save_lora_adapters,
    trainable_parameters,
)
from torchrl_wamopd.modules.noise_bank import LockedNoiseBank
from torchrl_wamopd.modules.policy import WAMPolicy, find_world_action_model
from torchrl_wamopd.modules.world_action_model import WAMKeys, WorldActionModel, shifted_sigmas

__all__ = [
    "LockedNoiseBank",
    "WAMKeys",
    "WAMPolicy",
    "WorldActionModel",
    "adapter_file_hparams",
    "apply_joint_lora",
    "find_world_action_model",
    "has_lora",
    "load_lora_adapters",
    "lora_parameters",
    "lora_state_dict",
    "merge_lora",
    "save_lora_adapters",
    "shifted_sigmas",
    "trainable_parameters",
]
