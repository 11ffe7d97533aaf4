"""JointLoRA: rank-r peft adapters on every Linear of the shared blocks, all else frozen.

The paper's parameter-efficient update (section "Parameter-efficient update"): adapters
on attention ``q``/``k``/``v``/``o`` and MLP ``fc1``/``fc2`` of shared blocks 0..N-1, so
both modality losses update the same adapters; embedders, timestep embedders and heads
stay frozen. Adapters save / load alone as safetensors.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import torch
from torch import nn

from torchrl_wamopd.models.transformer import WorldActionTransformer

__all__ = [
    "apply_joint_lora",
    "has_lora",
    "load_lora_adapters",
    "lora_parameters",
    "lora_state_dict",
    "merge_lora",
    "save_lora_adapters",
    "trainable_parameters",
]

_TARGETS = ("attn.q", "attn.k", "attn.v", "attn.o", "mlp.fc1", "mlp.fc2")


def _network(model: nn.Module) -> WorldActionTransformer:
    if isinstance(model, WorldActionTransformer):
        return model
    net = getattr(model, "network", None)
    if isinstance(net, WorldActionTransformer):
        return net
    raise TypeError(
        f"expected a WorldActionModel or WorldActionTransformer, got {type(model).__name__}"
    )


def apply_joint_lora(
    model: nn.Module,
    *,
    rank: int = 8,
    alpha: float | None = None,
    dropout: float = 0.0,
    blocks: str | Iterable[int] = "all",
    adapter_name: str = "default",
) -> nn.Module:
    """Inject JointLoRA adapters (peft ``inject_adapter_in_model``) and freeze the rest.

    Args:
        model: a :class:`~torchrl_wamopd.modules.WorldActionModel` or its transformer;
            modified in place and returned.

    Keyword Args:
        rank: LoRA rank r (paper: 8).
        alpha: LoRA alpha (default ``rank``, i.e. scaling 1).
        dropout: LoRA dropout.
        blocks: ``"all"`` or the indices of the shared blocks to adapt.
        adapter_name: peft adapter name.

    Returns:
        ``model``, with only the ``lora_`` parameters trainable. A fresh adapter has
        ``B = 0``, so outputs are unchanged.

    Examples:
        >>> from torchrl_wamopd.models import WAMConfig
        >>> net = WorldActionTransformer(WAMConfig(num_blocks=2, width=32, num_heads=2))
        >>> net = apply_joint_lora(net, rank=2)
        >>> sorted({n.split(".")[0] for n, _ in trainable_parameters(net)})
        ['blocks']
    """
    from peft import LoraConfig, inject_adapter_in_model

    net = _network(model)
    if has_lora(net):
        raise ValueError("the model already carries LoRA adapters; merge_lora first")
    n = len(net.blocks)
    idx = list(range(n)) if blocks == "all" else sorted({int(i) for i in blocks})
    bad = [i for i in idx if not 0 <= i < n]
    if bad or not idx:
        raise ValueError(f"blocks must be 'all' or indices in [0, {n}), got {blocks!r}")
    targets = [f"blocks.{i}.{t}" for i in idx for t in _TARGETS]
    config = LoraConfig(
        r=rank,
        lora_alpha=alpha if alpha is not None else rank,
        lora_dropout=dropout,
        target_modules=targets,
        bias="none",
    )
    inject_adapter_in_model(config, net, adapter_name=adapter_name)
    for name, param in model.named_parameters():
        param.requires_grad_("lora_" in name)
    return model


def has_lora(model: nn.Module) -> bool:
    """Whether any peft LoRA layer is inside ``model``."""
    from peft.tuners.lora import LoraLayer

    return any(isinstance(m, LoraLayer) for m in model.modules())


def lora_parameters(model: nn.Module) -> list[tuple[str, nn.Parameter]]:
    """``(name, parameter)`` of every LoRA adapter weight."""
    return [(n, p) for n, p in model.named_parameters() if "lora_" in n]


def trainable_parameters(model: nn.Module) -> list[tuple[str, nn.Parameter]]:
    """``(name, parameter)`` with ``requires_grad`` (after JointLoRA: the adapters only)."""
    return [(n, p) for n, p in model.named_parameters() if p.requires_grad]


def lora_state_dict(model: nn.Module) -> dict[str, torch.Tensor]:
    """The adapter weights alone, keyed by their names inside ``model``."""
    return {n: p.detach().contiguous().clone() for n, p in lora_parameters(model)}


def save_lora_adapters(model: nn.Module, path: str | Path) -> Path:
    """Write the adapter weights alone to a safetensors file ``path``."""
    from safetensors.torch import save_file

    state = lora_state_dict(model)
    if not state:
        raise ValueError("the model has no LoRA adapters to save")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_file(state, str(path))
    return path


def load_lora_adapters(model: nn.Module, path: str | Path) -> nn.Module:
    """Load adapters written by :func:`save_lora_adapters` into a JointLoRA'd ``model``.

    Every adapter of ``model`` must be in the file and vice versa; errors name the key
    and the file.
    """
    from torchrl_wamopd.models._checkpoint import load_tensors

    path = Path(path)
    state = load_tensors(path)
    own = dict(lora_parameters(model))
    if not own:
        raise ValueError(f"apply_joint_lora to the model before loading adapters from {path}")
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    if missing or unexpected:
        raise KeyError(f"{path}: missing adapter keys {missing[:3]}, unexpected {unexpected[:3]}")
    with torch.no_grad():
        for name, value in state.items():
            if own[name].shape != value.shape:
                raise ValueError(
                    f"{path}: adapter {name!r} has shape {tuple(value.shape)}, expected "
                    f"{tuple(own[name].shape)} (rank mismatch?)"
                )
            own[name].copy_(value)
    return model


def merge_lora(model: nn.Module) -> nn.Module:
    """Fold the adapters into the base Linears and remove them (in place); returns ``model``."""
    from peft.tuners.lora import LoraLayer

    for parent in list(model.modules()):
        for child_name, child in list(parent.named_children()):
            if isinstance(child, LoraLayer):
                child.merge()
                setattr(parent, child_name, child.get_base_layer())
    return model
