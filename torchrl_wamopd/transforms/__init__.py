"""torchrl_wamopd.transforms: frame encoding, the history window, teacher labels, the WAM env."""

from torchrl_wamopd.transforms.encode_frames import EncodeFrames
from torchrl_wamopd.transforms.history import WAMHistory, build_history_contexts
from torchrl_wamopd.transforms.teacher_labeler import TeacherLabeler
from torchrl_wamopd.transforms.teacher_pool import LabelWorkerError, TeacherLabelerPool
from torchrl_wamopd.transforms.wam_env import WAMEnv, make_wam_env

__all__ = [
    "EncodeFrames",
    "LabelWorkerError",
    "TeacherLabeler",
    "TeacherLabelerPool",
    "WAMEnv",
    "WAMHistory",
    "build_history_contexts",
    "make_wam_env",
]
