"""torchrl_wamopd.evaluation."""

__all__: list[str] = []
