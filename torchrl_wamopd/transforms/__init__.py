"""torchrl_wamopd.transforms: frame encoding and the history window (env and replay buffer)."""

from torchrl_wamopd.transforms.encode_frames import EncodeFrames
from torchrl_wamopd.transforms.history import WAMHistory, build_history_contexts

__all__ = ["EncodeFrames", "WAMHistory", "build_history_contexts"]
