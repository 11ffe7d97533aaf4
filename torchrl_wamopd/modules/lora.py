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
from torchrl_wamopd.utils.checks import check_float, check_int
from torchrl_wamopd.utils.io import atomic_file

#: ``format`` entry of an adapter file's safetensors metadata.
_FORMAT = "torchrl_wamopd.joint_lora"

__all__ = [
    "adapter_file_hparams",
    "apply_joint_lora",
    "has_lora",
    "load_lora_adapters",
    "load_lora_state_dict",
    "lora_hparams",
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
    rank = check_int(rank, "apply_joint_lora rank", low=1)
    if alpha is not None:
        alpha = check_float(alpha, "apply_joint_lora alpha", low=0.0, low_open=True)
    dropout = check_float(dropout, "apply_joint_lora dropout", low=0.0, high=1.0, high_open=True)
    if not isinstance(adapter_name, str) or not adapter_name:
        raise TypeError(
            f"apply_joint_lora adapter_name must be a non-empty str, got {adapter_name!r}"
        )
    n = len(net.blocks)
    if isinstance(blocks, str) and blocks != "all":
        raise ValueError(f"blocks must be 'all' or indices in [0, {n}), got {blocks!r}")
    if blocks == "all":
        idx = list(range(n))
    else:
        if not isinstance(blocks, Iterable):
            raise TypeError(f"blocks must be 'all' or indices in [0, {n}), got {blocks!r}")
        idx = sorted({check_int(i, "apply_joint_lora blocks entry") for i in blocks})
    bad = [i for i in idx if not 0 <= i < n]
    if bad or not idx:
        raise ValueError(f"blocks must be 'all' or indices in [0, {n}), got {blocks!r}")
    width = net.config.width
    if rank > width:
        raise ValueError(f"apply_joint_lora rank must be <= the model width {width}, got {rank}")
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


def lora_hparams(model: nn.Module) -> dict[str, float | int]:
    """``{"rank": r, "alpha": alpha}`` of the model's JointLoRA adapters.

    Raises:
        ValueError: no adapters, or adapters of different rank / alpha.

    Examples:
        >>> from torchrl_wamopd.models import WAMConfig
        >>> net = WorldActionTransformer(WAMConfig(num_blocks=1, width=32, num_heads=2))
        >>> lora_hparams(apply_joint_lora(net, rank=2, alpha=4.0))
        {'rank': 2, 'alpha': 4.0}
    """
    from peft.tuners.lora import LoraLayer

    seen = set()
    for m in model.modules():
        if isinstance(m, LoraLayer):
            for name, r in m.r.items():
                seen.add((int(r), float(m.lora_alpha[name])))
    if not seen:
        raise ValueError("the model has no LoRA adapters")
    if len(seen) > 1:
        raise ValueError(f"the model's adapters differ in (rank, alpha): {sorted(seen)}")
    rank, alpha = seen.pop()
    return {"rank": rank, "alpha": alpha}


def save_lora_adapters(model: nn.Module, path: str | Path) -> Path:
    """Write the adapter weights alone to a safetensors file ``path`` (atomically).

    The file's metadata carries the adapters' rank and alpha, checked by
    :func:`load_lora_adapters`.
    """
    from safetensors.torch import save_file

    state = lora_state_dict(model)
    if not state:
        raise ValueError("the model has no LoRA adapters to save")
    meta = {k: str(v) for k, v in lora_hparams(model).items()}
    meta["format"] = _FORMAT
    with atomic_file(path) as tmp:
        save_file(state, str(tmp), metadata=meta)
    return Path(path)


def adapter_file_hparams(path: str | Path) -> dict[str, float | int] | None:
    """``{"rank": r, "alpha": alpha}`` recorded in an adapter file, ``None`` if it has none.

    Files written by :func:`save_lora_adapters` record them; older files do not.

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: the file is not a safetensors file, or its metadata is unreadable.

    Examples:
        >>> import tempfile
        >>> from torchrl_wamopd.models import WAMConfig
        >>> net = WorldActionTransformer(WAMConfig(num_blocks=1, width=32, num_heads=2))
        >>> f = save_lora_adapters(apply_joint_lora(net, rank=4, alpha=8.0),
        ...                        Path(tempfile.mkdtemp()) / "adapters.safetensors")
        >>> adapter_file_hparams(f)
        {'rank': 4, 'alpha': 8.0}
    """
    from safetensors import SafetensorError, safe_open

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no adapter file at {path}")
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
    except (SafetensorError, OSError) as err:
        raise ValueError(f"{path}: not a readable safetensors adapter file ({err})") from err
    if "rank" not in meta and "alpha" not in meta:
        return None
    try:
        return {"rank": int(meta["rank"]), "alpha": float(meta["alpha"])}
    except (KeyError, ValueError) as err:
        raise ValueError(f"{path}: unreadable adapter metadata {meta}") from err


def load_lora_adapters(model: nn.Module, path: str | Path) -> nn.Module:
    """Load adapters written by :func:`save_lora_adapters` into a JointLoRA'd ``model``.

    All or nothing: the file's rank and alpha (when it records them), its keys and
    every tensor's shape and values are checked before any adapter is copied. Every
    adapter of ``model`` must be in the file and vice versa; errors name the key and
    the file.
    """
    from torchrl_wamopd.models._checkpoint import load_tensors

    path = Path(path)
    own = dict(lora_parameters(model))
    if not own:
        raise ValueError(f"apply_joint_lora to the model before loading adapters from {path}")
    state = load_tensors(path)
    theirs = adapter_file_hparams(path)
    if theirs is not None:
        mine = lora_hparams(model)
        if theirs != mine:
            raise ValueError(
                f"{path}: adapters of rank {theirs['rank']} / alpha {theirs['alpha']}, the model "
                f"has rank {mine['rank']} / alpha {mine['alpha']}"
            )
    return load_lora_state_dict(model, state, source=str(path))


def load_lora_state_dict(
    model: nn.Module, state: dict[str, torch.Tensor], *, source: str = "state dict"
) -> nn.Module:
    """Copy adapter weights (as :func:`lora_state_dict` gives them) into ``model``.

    All or nothing: keys, shapes and values (finite floats) are checked before any
    adapter is copied; errors name ``source`` and the key.

    Examples:
        >>> from torchrl_wamopd.models import WAMConfig
        >>> net = apply_joint_lora(
        ...     WorldActionTransformer(WAMConfig(num_blocks=1, width=32, num_heads=2)), rank=2
        ... )
        >>> state = {k: v + 1 for k, v in lora_state_dict(net).items()}
        >>> _ = load_lora_state_dict(net, state)
        >>> all(torch.equal(lora_state_dict(net)[k], v) for k, v in state.items())
        True
    """
    own = dict(lora_parameters(model))
    if not own:
        raise ValueError(f"apply_joint_lora to the model before loading adapters from {source}")
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    if missing or unexpected:
        raise KeyError(f"{source}: missing adapter keys {missing[:3]}, unexpected {unexpected[:3]}")
    for name, value in state.items():
        if own[name].shape != value.shape:
            raise ValueError(
                f"{source}: adapter {name!r} has shape {tuple(value.shape)}, expected "
                f"{tuple(own[name].shape)} (rank mismatch?)"
            )
        if not value.is_floating_point() or not torch.isfinite(value).all():
            raise ValueError(f"{source}: adapter {name!r} holds non-finite or non-float values")
    with torch.no_grad():
        for name, value in state.items():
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
