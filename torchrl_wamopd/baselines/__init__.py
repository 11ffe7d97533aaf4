"""torchrl_wamopd.baselines."""

__all__: list[str] = []
