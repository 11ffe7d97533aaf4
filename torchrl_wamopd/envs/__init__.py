"""torchrl_wamopd.envs."""

__all__: list[str] = []
