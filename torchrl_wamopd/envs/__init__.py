"""torchrl_wamopd.envs: ManiSkill3 as TorchRL envs, demonstrations and collectors."""

from torchrl_wamopd.envs.collectors import make_collector, make_env_fn
from torchrl_wamopd.envs.demos import DEMO_TASKS, generate_demos, load_demos, read_demo_metadata
from torchrl_wamopd.envs.maniskill import (
    SUPPORTED_OBS_MODES,
    ManiSkillEnv,
    ManiSkillWrapper,
    check_task_assets,
)
from torchrl_wamopd.envs.tasks import TASK_COND_DIM, TASKS, TaskSpec, get_task_spec

__all__ = [
    "ManiSkillEnv",
    "ManiSkillWrapper",
    "check_task_assets",
    "SUPPORTED_OBS_MODES",
    "TASKS",
    "TASK_COND_DIM",
    "TaskSpec",
    "get_task_spec",
    "generate_demos",
    "load_demos",
    "read_demo_metadata",
    "DEMO_TASKS",
    "make_collector",
    "make_env_fn",
]
