"""torchrl_wamopd.modules."""

__all__: list[str] = []
