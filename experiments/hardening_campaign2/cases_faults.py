"""Faults while writing: injected ENOSPC / EIO, interrupted writers, folders reused.

A fault case checks what is on disk afterwards itself: ``data_loss`` if a file that
was written before the fault changed or vanished, else the raised error is classified.
Errors are injected into ``os.replace`` / ``os.fsync`` (the sim is not mocked: none is used).
"""

from __future__ import annotations

import errno
import json
import os
from pathlib import Path
from unittest import mock

import torch
from _harness import case, classify_exception, tiny_model, tmp, write


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def fault_case(folder: Path, action, culprits, *, fail_on: int = 1, where="os.replace"):
    """Run ``action`` with the ``fail_on``-th call of ``where`` raising ENOSPC."""
    before = snapshot(folder)
    real = getattr(os, where.split(".")[1])
    calls = {"n": 0}

    def failing(*a, **k):
        calls["n"] += 1
        if calls["n"] == fail_on:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(*a, **k)

    try:
        with mock.patch(where, failing):
            action()
    except Exception as exc:  # noqa: BLE001
        if changed(folder, before):
            return "data_loss"
        return classify_exception(exc, culprits)
    return None


def changed_model():
    m = tiny_model()
    with torch.no_grad():
        for p in m.parameters():
            p.add_(1.0)
    return m


@case("faults", "model.safetensors", "config.json")
def model_save_enospc_on_second_replace():
    d = tmp() / "m"
    tiny_model().save_pretrained(d)
    return fault_case(d, lambda: changed_model().save_pretrained(d),
                      ("model.safetensors", "config.json"), fail_on=2)  # fmt: skip


@case("faults", "model.safetensors", "config.json")
def model_save_eio_on_fsync():
    d = tmp() / "m"
    tiny_model().save_pretrained(d)
    return fault_case(d, lambda: changed_model().save_pretrained(d),
                      ("model.safetensors", "config.json"), where="os.fsync")  # fmt: skip


@case("faults", "adapters.safetensors")
def adapters_save_enospc():
    from torchrl_wamopd.modules import apply_joint_lora, save_lora_adapters

    d = tmp()
    m = apply_joint_lora(tiny_model(), rank=2)
    save_lora_adapters(m, d / "adapters.safetensors")
    m2 = apply_joint_lora(changed_model(), rank=2)
    return fault_case(d, lambda: save_lora_adapters(m2, d / "adapters.safetensors"),
                      ("adapters.safetensors",))  # fmt: skip


@case("faults", "codec")
def codec_save_enospc():
    from _harness import tiny_codec

    d = tmp() / "codec"
    tiny_codec().save_pretrained(d)
    return fault_case(d, lambda: tiny_codec().save_pretrained(d),
                      ("codec.safetensors", "codec_config.json"), fail_on=2)  # fmt: skip


@case("faults", "PushCube-v1", "cache")
def outcome_cache_put_enospc():
    from torchrl_wamopd.evaluation.cache import OutcomeCache

    root = tmp()
    cache = OutcomeCache(root, env_key="k")
    key = cache.unit_key(1_000_000, 0, {})
    cache.put("PushCube-v1", "abc", {key: {"success": True}})
    key2 = cache.unit_key(1_000_001, 0, {})
    return fault_case(root, lambda: cache.put("PushCube-v1", "abc", {key2: {"success": False}}),
                      ("PushCube", "abc", ".json"))  # fmt: skip


@case("faults", "summary.json", "not JSON serializable", "float32")
def atomic_json_unserialisable_keeps_old():
    """A value json cannot write (a tensor) fails before the old file is touched."""
    from torchrl_wamopd.utils import atomic_write_json

    d = tmp()
    atomic_write_json(d / "summary.json", {"a": 1})
    before = snapshot(d)
    try:
        atomic_write_json(d / "summary.json", {"a": torch.tensor(2.0)})
    except Exception as exc:  # noqa: BLE001
        if snapshot(d) != before:
            return "data_loss"
        return classify_exception(exc, ("summary.json", "tensor", "Tensor"))
    return None


@case("faults", "result")
def atomic_dir_interrupted_keeps_old():
    from torchrl_wamopd.utils import atomic_dir

    d = tmp() / "result"
    with atomic_dir(d) as t:
        write(Path(t) / "a.txt", "old")
    try:
        with atomic_dir(d) as t:
            write(Path(t) / "a.txt", "new")
            raise KeyboardInterrupt
    except KeyboardInterrupt:
        pass
    return "resumed" if (d / "a.txt").read_text() == "old" else "data_loss"


@case("faults", "paired.json")
def paired_result_to_json_enospc():
    from torchrl_wamopd.evaluation import PairedResult

    d = tmp()
    f = write(d / "paired.json", json.dumps({"keep": True}))
    res = PairedResult.from_json(_tiny_result_file())
    return fault_case(d, lambda: res.to_json(f), ("paired.json",))


def _tiny_result_file() -> Path:
    """A real PairedResult from a one-unit, one-step evaluation of a still policy."""
    from cases_eval import hold, spec

    from torchrl_wamopd.evaluation import paired_evaluate

    f = tmp() / "res.json"
    paired_evaluate({"a": hold(), "b": hold()}, spec(), out_path=f)
    return f


def changed(folder: Path, before: dict[str, bytes]) -> list[str]:
    after = snapshot(folder)
    return [k for k, v in before.items() if after.get(k) != v]


@case("faults", "out", "overwrite")
def cli_eval_into_folder_of_an_opd_run():
    """eval --out on a folder holding an opd run: refused; the run's files are untouched."""
    from _harness import cli

    d = tmp() / "o"
    write(d / "command.json", json.dumps({"command": "opd", "opd_config": {"epochs": 3}}))
    write(d / "summary.json", json.dumps({"selected": "step_3"}))
    before = snapshot(d)
    got = cli("eval", "--seeds", "1", "--banks", "0", "--max-macro-steps", "1", "--out", str(d),
              culprits=("overwrite", "--out"))  # fmt: skip
    return "data_loss" if changed(d, before) else got


@case("faults", "resume", "checkpoint")
def cli_ppo_resume_without_checkpoint():
    """--resume into an empty folder: refused naming the missing checkpoint (or a fresh run)."""
    from _harness import cli

    d = tmp() / "o"
    d.mkdir()
    return cli(
        "ppo",
        "--resume",
        "--out",
        str(d),
        "--frames",
        "8",
        "--frames-per-batch",
        "4",
        "--num-minibatches",
        "1",
        "--eval-every",
        "0",
        "--eval-episodes",
        "1",
        "--max-episode-steps",
        "2",
        "--no-progress",
        culprits=("resume", "checkpoint"),
    )


@case("faults", "checkpoint.pt", "checkpoint")
def ppo_load_torn_checkpoint():
    from torchrl_wamopd.baselines import load_ppo_checkpoint

    f = write(tmp() / "checkpoint.pt", "PK\x03\x04 torn")
    load_ppo_checkpoint(f)


@case("faults", "resumed")
def opd_trainer_resume_after_interrupt():
    """Two-round OPD on the real simulator, interrupted after round 1, then resumed.

    Resumed is correct when the resumed run ends with the weights of an uninterrupted one.
    """
    from _opd_run import interrupted_equals_uninterrupted

    return interrupted_equals_uninterrupted()


_ = os  # os.replace / os.fsync are patched by name
