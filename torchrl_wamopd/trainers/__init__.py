"""torchrl_wamopd.trainers."""

__all__: list[str] = []
