"""torchrl_wamopd.transforms."""

__all__: list[str] = []
