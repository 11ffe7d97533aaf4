"""torchrl_wamopd.objectives."""

__all__: list[str] = []
