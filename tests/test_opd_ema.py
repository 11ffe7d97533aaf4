"""AdapterEMA: the moving average OPD's policy is made of, its swaps and its files."""

from pathlib import Path

import pytest
import torch
from safetensors.torch import save_file

from torchrl_wamopd.trainers.opd_ema import AdapterEMA


def _params():
    torch.manual_seed(0)
    return [("a", torch.nn.Parameter(torch.randn(3, 2))), ("b", torch.nn.Parameter(torch.randn(4)))]


def test_average_follows_the_warm_up_formula_and_swaps_exactly():
    named = _params()
    ema = AdapterEMA(named, decay=0.5)
    start = {n: p.detach().clone() for n, p in named}
    expect = dict(start)
    for step in range(4):
        with torch.no_grad():
            for _, p in named:
                p.add_(0.1 * (step + 1))
        d = min(0.5, (1 + step) / (10 + step))
        expect = {n: d * expect[n] + (1 - d) * p.detach() for n, p in named}
        ema.update()
    raw = {n: p.detach().clone() for n, p in named}
    for n in expect:
        torch.testing.assert_close(ema.shadow[n], expect[n])
    ema.to_model()
    ema.to_model()  # idempotent: the stash still holds the raw weights
    assert all(torch.equal(p, ema.shadow[n]) for n, p in named)
    with pytest.raises(RuntimeError, match="while the average is in the model"):
        ema.update()
    assert all(torch.equal(ema.raw_weights()[n], raw[n]) for n in raw)
    ema.restore()
    assert all(torch.equal(p, raw[n]) for n, p in named) and not ema.in_model


def test_raw_file_round_trips_and_bad_files_are_named(tmp_path):
    named = _params()
    ema = AdapterEMA(named, decay=0.9)
    with torch.no_grad():
        named[0][1].mul_(2.0)
    ema.update()
    ema.to_model()
    path = ema.save_raw(tmp_path / "raw.safetensors")
    other = AdapterEMA(named, decay=0.9)  # the model holds the average, as after a load
    other.load(path, updates=1)
    assert other.in_model and other.updates == 1
    assert all(torch.equal(other.raw_weights()[n], ema.raw_weights()[n]) for n, _ in named)
    save_file({"a": torch.zeros(3, 2)}, str(tmp_path / "short.safetensors"))
    with pytest.raises(ValueError, match=r"short\.safetensors: adapters missing \['b'\]"):
        other.load(tmp_path / "short.safetensors", updates=1)
    save_file({"a": torch.zeros(2, 3), "b": torch.zeros(4)}, str(tmp_path / "shape.safetensors"))
    with pytest.raises(ValueError, match=r"shape\.safetensors: a has shape \(2, 3\)"):
        other.load(tmp_path / "shape.safetensors", updates=1)
    with pytest.raises(ValueError, match="missing weights file"):
        other.load(tmp_path / "none.safetensors", updates=1)
    for bad in (0.0, 1.0, 1.5):
        with pytest.raises(ValueError, match="decay must be in"):
            AdapterEMA(named, decay=bad)
    with pytest.raises(ValueError, match="at least one parameter"):
        AdapterEMA([], decay=0.9)


def test_a_failed_raw_save_keeps_the_previous_file(tmp_path, monkeypatch):
    import safetensors.torch

    named = _params()
    ema = AdapterEMA(named, decay=0.9)
    path = ema.save_raw(tmp_path / "raw.safetensors")
    before = path.read_bytes()

    def torn(tensors, filename, metadata=None):  # writes half a file, then the disk is full
        Path(filename).write_bytes(b"\x00" * 7)
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(safetensors.torch, "save_file", torn)
    with torch.no_grad():
        named[0][1].add_(1.0)
    with pytest.raises(OSError, match="raw.safetensors"):
        ema.save_raw(path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["raw.safetensors"]
