"""torchrl_wamopd: on-policy distillation of video-first World Action Models.

A TorchRL extension. Sub-packages (dependencies point one way)::

    envs, models  <-  modules  <-  objectives, transforms  <-  trainers, evaluation, baselines  <-  cli

Examples:
    >>> import torchrl_wamopd
    >>> isinstance(torchrl_wamopd.__version__, str)
    True
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
