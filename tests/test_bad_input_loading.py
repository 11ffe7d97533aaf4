"""Checkpoints checked on load, saves all-or-nothing, a full disk named.

Every corrupted checkpoint must be refused with a typed error naming the file (and the
tensor), leaving the model in memory as it was; every writer interrupted part-way (its
serializer raising, or a full disk: ``OSError(ENOSPC)``) must leave the previous
version byte-identical, no temporary file behind, and name the file.
"""

import errno
import json
import os
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file, save_file

import torchrl_wamopd.utils.io as io_module
from torchrl_wamopd.models import CodecConfig, FrameAutoencoder, WAMConfig, WorldActionTransformer
from torchrl_wamopd.models._checkpoint import load_state, load_torch_file
from torchrl_wamopd.modules import WorldActionModel
from torchrl_wamopd.modules.lora import apply_joint_lora, load_lora_adapters, save_lora_adapters
from torchrl_wamopd.trainers.loop_checkpoint import LoopCheckpoint
from torchrl_wamopd.utils.io import atomic_files, atomic_write_json, atomic_write_text

CFG = WAMConfig(num_blocks=1, width=16, num_heads=2, history=1, chunk=2, action_dim=2,
                latent_channels=2, latent_size=4, proprio_dim=3)  # fmt: skip
CODEC = CodecConfig(image_size=16, latent_channels=2, latent_size=4, hidden=4)


def _build(kind):
    torch.manual_seed(0)
    if kind == "network":
        return WorldActionTransformer(CFG), "model.safetensors", "config.json"
    if kind == "model":
        return WorldActionModel(CFG), "model.safetensors", "config.json"
    return FrameAutoencoder(CODEC), "codec.safetensors", "codec_config.json"


def _load(kind, d):
    cls = {"network": WorldActionTransformer, "model": WorldActionModel, "codec": FrameAutoencoder}
    return cls[kind].from_pretrained(d)


def _snapshot(module):
    return {k: v.clone() for k, v in module.state_dict().items()}


def _same(a, b):
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def _files(d: Path):
    return {p.name: p.read_bytes() for p in sorted(d.iterdir())}


def _first_float(state):
    return next(k for k, v in state.items() if v.is_floating_point() and v.numel() > 1)


def _corrupt_weights(path: Path, how: str) -> str | None:
    """Damage a safetensors file; returns the key the error must name (if any)."""
    if how == "empty":
        path.write_bytes(b"")
        return None
    if how == "truncated":
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
        return None
    if how == "garbage":
        path.write_bytes(b"\x00not a safetensors file" * 8)
        return None
    if how == "deleted":
        path.unlink()
        return None
    state = load_file(str(path))
    key = _first_float(state)
    if how == "missing":
        del state[key]
    elif how == "extra":
        key = "surplus.weight"
        state[key] = torch.zeros(2)
    elif how == "shape":
        state[key] = torch.zeros(*state[key].shape[:-1], state[key].shape[-1] + 1)
    elif how in ("nan", "inf", "-inf"):
        state[key] = state[key].clone()
        state[key].view(-1)[0] = float(how)
    elif how == "int":
        state[key] = state[key].to(torch.int32)
    save_file(state, str(path))
    return key


WEIGHT_FAULTS = {
    "empty": (ValueError, "empty"),
    "truncated": (ValueError, "corrupt weights file"),
    "garbage": (ValueError, "corrupt weights file"),
    "deleted": (ValueError, "missing weights file"),
    "missing": (KeyError, "missing"),
    "extra": (KeyError, "unexpected"),
    "shape": (ValueError, "has shape"),
    "nan": (ValueError, "non-finite"),
    "inf": (ValueError, "non-finite"),
    "-inf": (ValueError, "non-finite"),
    "int": (TypeError, "dtype"),
}


@pytest.mark.parametrize("kind", ["network", "model", "codec"])
@pytest.mark.parametrize("how", list(WEIGHT_FAULTS))
def test_corrupt_weights_are_refused_naming_file_and_tensor(kind, how, tmp_path):
    module, weights, _ = _build(kind)
    module.save_pretrained(tmp_path / "m")
    path = tmp_path / "m" / weights
    key = _corrupt_weights(path, how)
    error, words = WEIGHT_FAULTS[how]
    with pytest.raises(error) as info:
        _load(kind, tmp_path / "m")
    msg = str(info.value)
    assert words in msg and weights in msg, msg
    if key is not None:
        assert repr(key) in msg or key in msg, msg


@pytest.mark.parametrize("how", ["missing", "extra", "shape", "nan", "int", "truncated"])
def test_a_refused_load_leaves_the_model_in_memory_unchanged(how, tmp_path):
    module, weights, _ = _build("network")
    module.save_pretrained(tmp_path / "m")
    _corrupt_weights(tmp_path / "m" / weights, how)
    target = WorldActionTransformer(CFG)
    before = _snapshot(target)
    with pytest.raises((KeyError, ValueError, TypeError), match=weights):
        load_state(target, tmp_path / "m" / weights)
    assert _same(before, _snapshot(target))


CONFIG_FAULTS = {
    "deleted": (None, ValueError, "missing config file"),
    "empty": ("", ValueError, "corrupt config file"),
    "torn": ('{"width": 1', ValueError, "corrupt config file"),
    "list": ("[1, 2]", ValueError, "JSON object"),
    "unknown": ('{"widht": 16}', ValueError, "widht"),
    "bad value": ('{"width": -4}', ValueError, "width"),
    "wrong type": ('{"width": "wide"}', TypeError, "width"),
}


def _config_text(kind, text):
    if kind != "model" or text in (None, "", '{"width": 1', "[1, 2]"):
        return text
    return json.dumps({"network": json.loads(text), "sampler": {}})


@pytest.mark.parametrize("kind", ["network", "model", "codec"])
@pytest.mark.parametrize("how", list(CONFIG_FAULTS))
def test_bad_config_files_are_refused_naming_the_file(kind, how, tmp_path):
    module, _, config = _build(kind)
    module.save_pretrained(tmp_path / "m")
    text, error, words = CONFIG_FAULTS[how]
    if kind == "codec" and how in ("bad value", "wrong type", "unknown"):
        text = text.replace("width", "hidden").replace("widht", "hiddn")
        words = words.replace("width", "hidden").replace("widht", "hiddn")
    path = tmp_path / "m" / config
    if text is None:
        path.unlink()
    else:
        path.write_text(_config_text(kind, text))
    with pytest.raises(error) as info:
        _load(kind, tmp_path / "m")
    assert words in str(info.value) and config in str(info.value), str(info.value)


def test_a_config_of_another_size_is_a_shape_mismatch_naming_the_tensor(tmp_path):
    WorldActionTransformer(CFG).save_pretrained(tmp_path / "m")
    cfg = json.loads((tmp_path / "m" / "config.json").read_text())
    (tmp_path / "m" / "config.json").write_text(json.dumps({**cfg, "width": 32}))
    with pytest.raises(ValueError, match=r"model\.safetensors: key '.*' has shape .* mismatch"):
        WorldActionTransformer.from_pretrained(tmp_path / "m")


def test_model_config_without_network_or_with_a_bad_sampler(tmp_path):
    WorldActionModel(CFG).save_pretrained(tmp_path / "m")
    path = tmp_path / "m" / "config.json"
    path.write_text(json.dumps({"sampler": {}}))
    with pytest.raises(ValueError, match="config.json needs a 'network'"):
        WorldActionModel.from_pretrained(tmp_path / "m")
    path.write_text(json.dumps({"network": json.loads(json.dumps(CFG.__dict__)),
                                "sampler": {"sampler": "rk9"}}))  # fmt: skip
    with pytest.raises(ValueError, match=r"config\.json \(sampler\)"):
        WorldActionModel.from_pretrained(tmp_path / "m")


# ---------------------------------------------------------------------- adapters
@pytest.fixture()
def adapted():
    torch.manual_seed(0)
    return apply_joint_lora(WorldActionTransformer(CFG), rank=2, alpha=4.0)


@pytest.mark.parametrize("how", ["empty", "truncated", "garbage", "missing", "extra", "shape",
                                 "nan", "inf", "int"])  # fmt: skip
def test_corrupt_adapter_files_are_refused_and_the_model_kept(how, adapted, tmp_path):
    path = save_lora_adapters(adapted, tmp_path / "adapters.safetensors")
    meta = None
    if how not in ("empty", "truncated", "garbage"):
        from safetensors import safe_open

        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata()
    key = _corrupt_weights(path, how)
    if meta is not None:  # keep rank / alpha so the tensor check is what refuses
        save_file(load_file(str(path)), str(path), metadata=meta)
    target = apply_joint_lora(WorldActionTransformer(CFG), rank=2, alpha=4.0)
    before = _snapshot(target)
    with pytest.raises((KeyError, ValueError)) as info:
        load_lora_adapters(target, path)
    assert "adapters.safetensors" in str(info.value), str(info.value)
    if key is not None:
        assert key in str(info.value), str(info.value)
    assert _same(before, _snapshot(target))


# ---------------------------------------------------------------------- torch files
@pytest.mark.parametrize(
    "content, words",
    [(b"", "is empty"), (b"\x80\x02garbage", "torn or not a torch file"), (None, "no PPO")],
)
def test_torn_ppo_checkpoints_are_named(content, words, tmp_path):
    from torchrl_wamopd.baselines import load_ppo_checkpoint

    path = tmp_path / "checkpoint.pt"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(ValueError, match=words) as info:
        load_ppo_checkpoint(tmp_path)
    assert "checkpoint.pt" in str(info.value)


@pytest.mark.parametrize("payload, error, words", [
    ([1, 2], ValueError, "holds a list"),
    ({"config": {}}, KeyError, "lacks"),
])  # fmt: skip
def test_ppo_checkpoints_of_the_wrong_layout_are_named(payload, error, words, tmp_path):
    from torchrl_wamopd.baselines import load_ppo_checkpoint

    torch.save(payload, tmp_path / "checkpoint.pt")
    with pytest.raises(error, match=words) as info:
        load_ppo_checkpoint(tmp_path / "checkpoint.pt")
    assert "checkpoint.pt" in str(info.value)


def test_a_truncated_torch_file_is_named(tmp_path):
    path = tmp_path / "loop.pt"
    torch.save({"a": torch.zeros(100)}, path)
    path.write_bytes(path.read_bytes()[:50])
    with pytest.raises(ValueError, match="loop.pt.*torn"):
        load_torch_file(path)


def _loop(tmp_path):
    net = torch.nn.Linear(2, 1)
    opt = torch.optim.AdamW(net.parameters())
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda i: 1.0)
    return net, opt, sched, torch.Generator().manual_seed(0)


@pytest.mark.parametrize("how", ["nan", "missing"])
def test_loop_checkpoints_are_validated_before_loading(how, tmp_path):
    net, opt, sched, gen = _loop(tmp_path)
    ckpt = LoopCheckpoint(tmp_path / "loop.pt", every=1, key="k")
    ckpt.maybe_save(1, net, opt, sched, gen, losses=[1.0])
    state = torch.load(tmp_path / "loop.pt", weights_only=True)
    if how == "nan":
        state["module"]["weight"] = torch.full((1, 2), float("nan"))
    else:
        del state["module"]["bias"]
    torch.save(state, tmp_path / "loop.pt")
    fresh = torch.nn.Linear(2, 1)
    before = _snapshot(fresh)
    with pytest.raises((ValueError, KeyError), match=r"loop\.pt module.*(weight|bias)"):
        LoopCheckpoint(tmp_path / "loop.pt", every=1, key="k").restore(fresh, opt, sched, gen)
    assert _same(before, _snapshot(fresh))


# ---------------------------------------------------------------------- writers
class Boom(RuntimeError):
    """Stands for a serializer failing part-way."""


def _half_then(exc):
    """A ``save_file`` that writes half a file, then raises ``exc``."""
    real = save_file

    def fake(state, filename, *args, **kwargs):
        real(state, filename, *args, **kwargs)
        data = Path(filename).read_bytes()
        Path(filename).write_bytes(data[: len(data) // 2])
        raise exc

    return fake


def _enospc():
    return OSError(errno.ENOSPC, "No space left on device")


def _writer_cases():
    def model(d, mp):
        m, *_ = _build("model")
        with torch.no_grad():
            for p in m.parameters():
                p.add_(1.0)
        m.save_pretrained(d)

    def network(d, mp):
        torch.manual_seed(3)
        WorldActionTransformer(CFG).save_pretrained(d)

    def codec(d, mp):
        FrameAutoencoder(CODEC).save_pretrained(d)

    def adapters(d, mp):
        torch.manual_seed(1)
        save_lora_adapters(apply_joint_lora(WorldActionTransformer(CFG), rank=2),
                           d / "adapters.safetensors")  # fmt: skip

    return {"model": model, "network": network, "codec": codec, "adapters": adapters}


WRITERS = _writer_cases()


def _first_version(name, d):
    if name == "adapters":
        torch.manual_seed(0)
        save_lora_adapters(apply_joint_lora(WorldActionTransformer(CFG), rank=2),
                           d / "adapters.safetensors")  # fmt: skip
    else:
        _build({"model": "model", "network": "network", "codec": "codec"}[name])[0].save_pretrained(
            d
        )


@pytest.mark.parametrize("name", list(WRITERS))
@pytest.mark.parametrize("fault", ["serializer", "enospc"])
def test_safetensors_writers_keep_the_previous_version(name, fault, tmp_path, monkeypatch):
    d = tmp_path / "ckpt"
    _first_version(name, d)
    before = _files(d)
    exc = Boom("serializer died") if fault == "serializer" else _enospc()
    monkeypatch.setattr("safetensors.torch.save_file", _half_then(exc))
    with pytest.raises((Boom, OSError)) as info:
        WRITERS[name](d, monkeypatch)
    if fault == "enospc":
        assert info.value.errno == errno.ENOSPC
        assert ".safetensors" in str(info.value) and str(d) in str(info.value), str(info.value)
    assert _files(d) == before  # byte-identical, no temporary file left


@pytest.mark.parametrize("fault", ["first", "second"])
def test_a_failed_replace_puts_every_file_back(fault, tmp_path, monkeypatch):
    d = tmp_path / "m"
    WorldActionTransformer(CFG).save_pretrained(d)
    before = _files(d)
    real, calls = os.replace, []

    def replace(src, dst):
        calls.append(dst)
        if len(calls) == (1 if fault == "first" else 2):
            raise _enospc()
        return real(src, dst)

    monkeypatch.setattr(io_module.os, "replace", replace)
    torch.manual_seed(5)
    with pytest.raises(OSError, match="No space left") as info:
        WorldActionTransformer(CFG).save_pretrained(d)
    assert ("model.safetensors" if fault == "first" else "config.json") in str(info.value)
    monkeypatch.undo()
    assert _files(d) == before
    WorldActionTransformer.from_pretrained(d)


def _json_writers():
    from torchrl_wamopd.evaluation.cache import OutcomeCache
    from torchrl_wamopd.evaluation.result import PairedResult

    def record(path, value):
        PairedResult({"reference": "a", "policies": ["a"]},
                     [{"task": "T", "seed": 1, "bank": 0,
                       "outcomes": {"a": {"success": value}}}]).to_json(path)  # fmt: skip

    def cache(path, value):
        OutcomeCache(path.parent.parent).put(path.parent.name, path.stem, {"k": {"s": value}})

    return {
        "atomic_write_json": lambda p, v: atomic_write_json(p, {"v": v}),
        "atomic_write_text": lambda p, v: atomic_write_text(p, f"value {v}"),
        "evaluation record": record,
        "outcome cache": cache,
    }


JSON_WRITERS = _json_writers()


@pytest.mark.parametrize("name", list(JSON_WRITERS))
@pytest.mark.parametrize("where", ["write", "fsync"])
def test_json_records_survive_a_full_disk(name, where, tmp_path, monkeypatch):
    path = tmp_path / "PushCube-v1" / "abc.json"
    JSON_WRITERS[name](path, True)
    before = _files(path.parent)
    real_write = os.write

    def write(fd, data):  # half the bytes reach the disk, then it is full
        real_write(fd, bytes(data[: max(1, len(data) // 2)]))
        raise _enospc()

    def fsync(fd):
        raise _enospc()

    monkeypatch.setattr(io_module.os, where, write if where == "write" else fsync)
    with pytest.raises(OSError) as info:
        JSON_WRITERS[name](path, False)
    monkeypatch.undo()
    assert info.value.errno == errno.ENOSPC and str(path) in str(info.value), str(info.value)
    assert _files(path.parent) == before


def test_figures_are_written_atomically(tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from torchrl_wamopd.evaluation.plots import save_figure

    path = save_figure(plt.figure(), tmp_path / "fig.png")
    before = path.read_bytes()
    fig = plt.figure()

    def savefig(*args, **kwargs):
        Path(args[0]).write_bytes(b"half")
        raise _enospc()

    monkeypatch.setattr(fig, "savefig", savefig)
    with pytest.raises(OSError, match="fig.png"):
        save_figure(fig, path)
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["fig.png"]


def test_loop_checkpoint_save_survives_a_full_disk(tmp_path, monkeypatch):
    net, opt, sched, gen = _loop(tmp_path)
    ckpt = LoopCheckpoint(tmp_path / "loop.pt", every=1, key="k")
    ckpt.maybe_save(1, net, opt, sched, gen, losses=[1.0])
    before = _files(tmp_path)
    real_write = os.write

    def write(fd, data):  # 10 bytes reach the disk, then it is full
        real_write(fd, bytes(data[:10]))
        raise _enospc()

    monkeypatch.setattr(io_module.os, "write", write)
    with pytest.raises(OSError, match="loop.pt"):
        ckpt.maybe_save(2, net, opt, sched, gen, losses=[1.0, 0.5])
    monkeypatch.undo()
    assert _files(tmp_path) == before


def test_atomic_files_leave_nothing_when_the_block_raises(tmp_path):
    (tmp_path / "a").write_text("old a")
    with pytest.raises(Boom):
        with atomic_files(tmp_path / "a", tmp_path / "b") as (a, b):
            a.write_text("new a")
            raise Boom("mid-way")
    assert _files(tmp_path) == {"a": b"old a"}
