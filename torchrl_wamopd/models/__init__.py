"""torchrl_wamopd.models."""

__all__: list[str] = []
