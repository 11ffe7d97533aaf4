"""A campaign of bad inputs and faults, run from outside the test suite.

Each case is a bad CLI line (run as a subprocess), a corrupt file, a bad argument to
a public API, a misused env or a fault injected into a writer. Its outcome is one of:

- ``clear``: a typed error raised by the project whose message names the culprit (for
  the CLI: a non-zero exit, no traceback, a last line naming the flag / file / value);
- ``unclear``: an error, but from inside a dependency or naming nothing;
- ``silent``: accepted without an error;
- ``lost``: a fault changed or removed data that was already written.

Usage::

    python scripts/hardening_campaign.py [--only CLASS] [--verbose]

Prints per class the four counts and the overall share of clear outcomes; exits 1
when any case loses data. Runs in a few minutes on one CPU core (one small ManiSkill
env, tiny models).
"""

from __future__ import annotations

import argparse
import errno
import json
import os
import subprocess
import sys
import tempfile
import traceback
from collections import Counter, defaultdict
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
TYPED = (TypeError, ValueError, KeyError, RuntimeError, OSError, IndexError)
RESULTS: dict[str, Counter] = defaultdict(Counter)
DETAILS: list[tuple[str, str, str, str]] = []
TMP = Path(tempfile.mkdtemp(prefix="hardening_"))


def _by_project(err: BaseException) -> bool:
    frames = traceback.extract_tb(err.__traceback__)
    return bool(frames) and "torchrl_wamopd" in frames[-1].filename


def record(cls: str, name: str, outcome: str, detail: str = "") -> None:
    RESULTS[cls][outcome] += 1
    DETAILS.append((cls, name, outcome, detail[:160]))


def case(cls: str, name: str, fn, *culprits: str, lost=None) -> None:
    """Run ``fn``; clear if it raises a typed project error naming every culprit."""
    try:
        fn()
    except Exception as err:  # noqa: BLE001 - the campaign classifies every error
        msg = f"{err}"
        if lost is not None and lost():
            return record(cls, name, "lost", msg)
        named = all(c.lower() in msg.lower() for c in culprits)
        ok = isinstance(err, TYPED) and named and _by_project(err)
        return record(cls, name, "clear" if ok else "unclear", f"{type(err).__name__}: {msg}")
    if lost is not None and lost():
        return record(cls, name, "lost", "no error")
    record(cls, name, "silent", "no error")


# ---------------------------------------------------------------------- cli
def cli_cases() -> None:
    bad_json = TMP / "cli_list.json"
    bad_json.write_text("[1, 2, 3]")
    torn = TMP / "cli_torn.json"
    torn.write_text('{"lr": 0.1, ')
    unknown = TMP / "cli_unknown.json"
    unknown.write_text('{"learning_rate": 0.1}')
    wrong = TMP / "cli_wrong.json"
    wrong.write_text('{"lr": "fast"}')
    out = str(TMP / "cli_out")
    lines = [
        (["smoke", "--steps", "-2", "--print-config"], "steps"),
        (["smoke", "--steps", "1.5", "--print-config"], "steps"),
        (["smoke", "--seed", "-9", "--print-config"], "seed"),
        (["smoke", "--image-size", "0", "--print-config"], "image"),
        (["demos", "--num-demos", "0", "--print-config"], "demos"),
        (["demos", "--seed", "99999999999", "--out", out, "--print-config"], "seed"),
        (["ppo", "--lr", "nan", "--print-config"], "lr"),
        (["ppo", "--gamma", "1.5", "--print-config"], "gamma"),
        (["ppo", "--gae-lambda", "-0.1", "--print-config"], "lambda"),
        (["ppo", "--update-epochs", "0", "--print-config"], "epochs"),
        (["ppo", "--frames", "many", "--print-config"], "frames"),
        (["ppo", "--eval-episodes", "-1", "--print-config"], "episodes"),
        (["ppo", "--config", str(bad_json), "--print-config"], bad_json.name),
        (["ppo", "--config", str(torn), "--print-config"], torn.name),
        (["ppo", "--config", str(unknown), "--print-config"], "learning_rate"),
        (["ppo", "--config", str(wrong), "--print-config"], "lr"),
        (["ppo", "--config", str(TMP / "absent.json"), "--print-config"], "absent.json"),
        (["opd", "--lr", "0", "--out", out, "--print-config"], "lr"),
        (["opd", "--rounds", "-1", "--out", out, "--print-config"], "rounds"),
        (["opd", "--batch-size", "2.5", "--out", out, "--print-config"], "batch"),
        (["opd", "--ema-decay", "1.5", "--out", out, "--print-config"], "ema"),
        (["opd", "--label-draws", "0", "--out", out, "--print-config"], "draws"),
        (["eval", "--seeds", "0", "--out", out, "--print-config"], "seeds"),
        (["eval", "--banks", "-1", "--out", out, "--print-config"], "banks"),
        (["eval", "--max-macro-steps", "0", "--out", out, "--print-config"], "macro"),
        (["nonsense-command"], "nonsense-command"),
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    env.pop("WAMOPD_DEBUG", None)
    for argv, culprit in lines:
        name = " ".join(argv)
        proc = subprocess.run(
            [sys.executable, "-m", "torchrl_wamopd.cli", *argv],
            cwd=ROOT, capture_output=True, text=True, env=env, timeout=300,
        )  # fmt: skip
        err = proc.stderr.strip().splitlines()
        last = err[-1] if err else ""
        if proc.returncode == 0:
            record("cli", name, "silent", proc.stdout[-120:])
        elif "Traceback" in proc.stderr or culprit.lower() not in last.lower():
            record("cli", name, "unclear", last or proc.stderr[-160:])
        else:
            record("cli", name, "clear", last)


# ---------------------------------------------------------------------- checkpoints
def checkpoint_cases() -> None:
    from safetensors.torch import load_file, save_file

    from torchrl_wamopd.models import CodecConfig, FrameAutoencoder, WAMConfig
    from torchrl_wamopd.models import WorldActionTransformer as Net
    from torchrl_wamopd.modules import WorldActionModel
    from torchrl_wamopd.modules.lora import apply_joint_lora, load_lora_adapters, save_lora_adapters

    cfg = WAMConfig(num_blocks=1, width=8, num_heads=1, history=1, chunk=1, action_dim=1,
                    latent_channels=1, latent_size=2, proprio_dim=1, patch_size=1)  # fmt: skip

    def saved(name, maker=lambda: Net(cfg)):
        d = TMP / "ckpt" / name
        maker().save_pretrained(d)
        return d

    def edit_weights(d, fn, fname="model.safetensors"):
        state = load_file(str(d / fname))
        fn(state)
        save_file(state, str(d / fname))

    def scale_up(state):  # every tensor doubled along its last axis
        k = sorted(state)[-1]
        state[k] = torch.cat([state[k], state[k]], -1)

    variants = {
        "weights one byte long": lambda d: (d / "model.safetensors").write_bytes(b"x"),
        "weights = a JSON file": lambda d: (d / "model.safetensors").write_text("{}"),
        "weights last byte cut": lambda d: (d / "model.safetensors").write_bytes(
            (d / "model.safetensors").read_bytes()[:-1]
        ),
        "all tensors dropped": lambda d: edit_weights(d, lambda s: [s.pop(k) for k in list(s)]),
        "a tensor renamed": lambda d: edit_weights(
            d, lambda s: s.__setitem__("renamed", s.pop(sorted(s)[0]))
        ),
        "last tensor widened": lambda d: edit_weights(d, scale_up),
        "a tensor of float16": lambda d: edit_weights(
            d, lambda s: s.__setitem__(sorted(s)[0], s[sorted(s)[0]].half().float() * float("inf"))
        ),
        "config is a number": lambda d: (d / "config.json").write_text("42"),
        "config binary junk": lambda d: (d / "config.json").write_bytes(b"\xff\xfe\x00"),
        "config heads zero": lambda d: (d / "config.json").write_text(
            json.dumps({**json.loads((d / "config.json").read_text()), "num_heads": 0})
        ),
        "config width float": lambda d: (d / "config.json").write_text(
            json.dumps({**json.loads((d / "config.json").read_text()), "width": 8.5})
        ),
        "config folder instead": lambda d: ((d / "config.json").unlink(),
                                            (d / "config.json").mkdir()),  # fmt: skip
    }  # fmt: skip
    culprit = {"config is a number": "config.json", "config binary junk": "config.json",
               "config heads zero": "num_heads", "config width float": "width",
               "config folder instead": "config.json"}  # fmt: skip
    for i, (name, damage) in enumerate(variants.items()):
        d = saved(f"net{i}")
        damage(d)
        case("checkpoints", f"network: {name}", lambda d=d: Net.from_pretrained(d),
             culprit.get(name, "model.safetensors"))  # fmt: skip

    # the full model and the codec, a few of the same kinds of damage
    for name in ("weights last byte cut", "a tensor renamed", "last tensor widened"):
        d = saved(f"wam-{name}", lambda: WorldActionModel(cfg))
        variants[name](d)
        case("checkpoints", f"model: {name}", lambda d=d: WorldActionModel.from_pretrained(d),
             "model.safetensors")  # fmt: skip
    codec_cfg = CodecConfig(image_size=8, latent_channels=1, latent_size=2, hidden=2)
    for name, fn, c in [
        ("weights zeroed file", lambda d: (d / "codec.safetensors").write_bytes(b"\0" * 64),
         "codec.safetensors"),
        ("latent_size not dividing", lambda d: (d / "codec_config.json").write_text(
            json.dumps({"image_size": 8, "latent_size": 3})), "latent_size"),
        ("hidden string", lambda d: (d / "codec_config.json").write_text(
            json.dumps({"hidden": "2"})), "hidden"),
        ("fov negative", lambda d: (d / "codec_config.json").write_text(
            json.dumps({"image_size": 8, "latent_size": 2, "camera_fov": -1.0})), "camera_fov"),
    ]:  # fmt: skip
        d = saved(f"codec-{name}", lambda: FrameAutoencoder(codec_cfg))
        fn(d)
        case("checkpoints", f"codec: {name}", lambda d=d: FrameAutoencoder.from_pretrained(d), c)

    # adapters: the model in memory must stay as it was
    base = apply_joint_lora(Net(cfg), rank=1)
    good = save_lora_adapters(base, TMP / "ckpt" / "adapters.safetensors")
    for name, fn in [
        ("adapter of rank 2", lambda: save_lora_adapters(apply_joint_lora(Net(cfg), rank=2),
                                                         good.with_name("r2.safetensors"))),
        ("adapter file cut", lambda: good.with_name("cut.safetensors").write_bytes(
            good.read_bytes()[:40]) and good.with_name("cut.safetensors")),
        ("a model's weights as adapters", lambda: Net(cfg).save_pretrained(TMP / "ckpt" / "as")
         and TMP / "ckpt" / "as" / "model.safetensors"),
    ]:  # fmt: skip
        path = fn()
        target = apply_joint_lora(Net(cfg), rank=1)
        before = {k: v.clone() for k, v in target.state_dict().items()}

        def changed(target=target, before=before):
            now = target.state_dict()
            return any(not torch.equal(now[k], v) for k, v in before.items())

        case("checkpoints", name, lambda p=path, t=target: load_lora_adapters(t, p),
             Path(path).name, lost=changed)  # fmt: skip
    case("checkpoints", "adapters into a model without LoRA",
         lambda: load_lora_adapters(Net(cfg), good), "apply_joint_lora")  # fmt: skip

    # PPO / loop checkpoints: torch files
    from torchrl_wamopd.baselines import load_ppo_checkpoint
    from torchrl_wamopd.trainers.loop_checkpoint import LoopCheckpoint

    d = TMP / "ckpt" / "ppo"
    d.mkdir(parents=True)
    for name, payload in [("a tensor", torch.zeros(2)), ("a dict of nothing", {}),
                          ("text file", None)]:  # fmt: skip
        p = d / f"{name.replace(' ', '_')}.pt"
        p.write_text("not torch") if payload is None else torch.save(payload, p)
        case("checkpoints", f"ppo checkpoint: {name}", lambda p=p: load_ppo_checkpoint(p), p.name)
    net = torch.nn.Linear(2, 2)
    opt = torch.optim.SGD(net.parameters(), lr=0.1)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda i: 1.0)
    gen = torch.Generator()
    ckpt = LoopCheckpoint(d / "loop.pt", every=1, key="k")
    ckpt.maybe_save(1, net, opt, sched, gen, losses=[0.1])
    case("checkpoints", "loop checkpoint into a bigger net",
         lambda: LoopCheckpoint(d / "loop.pt", every=1, key="k").restore(
             torch.nn.Linear(2, 3), opt, sched, gen), "weight")  # fmt: skip
    (d / "loop2.pt").write_bytes((d / "loop.pt").read_bytes()[:100])
    case("checkpoints", "loop checkpoint torn",
         lambda: LoopCheckpoint(d / "loop2.pt", every=1, key="k").restore(net, opt, sched, gen),
         "loop2.pt")  # fmt: skip


# ---------------------------------------------------------------------- configs / tensors
def config_cases() -> None:
    from torchrl_wamopd.models import CodecConfig, WAMConfig
    from torchrl_wamopd.modules.lora import apply_joint_lora
    from torchrl_wamopd.modules.noise_bank import LockedNoiseBank
    from torchrl_wamopd.utils.checks import check_seeds

    for field, value in [("num_heads", 0), ("width", 7.0), ("mlp_ratio", float("inf")),
                         ("chunk", "8"), ("history_actions", 1), ("patch_size", 3),
                         ("proprio_dim", -1), ("latent_channels", None)]:  # fmt: skip
        case("configs", f"WAMConfig({field}={value!r})",
             lambda f=field, v=value: WAMConfig(**{f: v}), field)  # fmt: skip
    for field, value in [("image_size", 0), ("latent_size", 5), ("hidden", 1.5)]:
        case("configs", f"CodecConfig({field}={value!r})",
             lambda f=field, v=value: CodecConfig(**{f: v}), field)  # fmt: skip
    from torchrl_wamopd.models import WorldActionTransformer as Net

    net = Net(WAMConfig(num_blocks=1, width=8, num_heads=1, history=1, chunk=1, action_dim=1,
                        latent_channels=1, latent_size=2, proprio_dim=1, patch_size=1))  # fmt: skip
    for kwargs, c in [(dict(rank=0), "rank"), (dict(rank=2, alpha=-1.0), "alpha"),
                      (dict(rank="4"), "rank")]:  # fmt: skip
        case("configs", f"apply_joint_lora({kwargs})",
             lambda k=kwargs: apply_joint_lora(Net(net.config), **k), c)  # fmt: skip
    for args, c in [(("",), "task"), (("T", -2), "bank_id"), (("T", 1.5), "bank_id")]:
        case("configs", f"LockedNoiseBank{args}", lambda a=args: LockedNoiseBank(*a), c)
    bank = LockedNoiseBank("T", 0)
    for kwargs, c in [(dict(seed=1, role="", chunk_index=0, shape=(2,)), "role"),
                      (dict(seed=1, role="a", chunk_index=-5, shape=(2,)), "chunk_index"),
                      (dict(seed=1.0, role="a", chunk_index=0, shape=(2,)), "seed")]:  # fmt: skip
        case("tensors", f"noise({kwargs})", lambda k=kwargs: bank.noise(**k), c)
    case("tensors", "noise of dtype int", lambda: bank.noise(
        seed=1, role="a", chunk_index=0, shape=(2,), dtype=torch.int32), "dtype")  # fmt: skip
    for seeds, c in [([1, 1], "repeated"), ("123", "seeds"), ([2**33], "seeds[0]")]:
        case("configs", f"check_seeds({seeds!r})", lambda s=seeds: check_seeds(s, "seeds"), c)


# ---------------------------------------------------------------------- env
def env_cases() -> None:
    from tensordict import TensorDict

    from torchrl_wamopd.envs import ManiSkillEnv

    env = ManiSkillEnv("PullCube-v1", obs_mode="state", action_chunk=3)
    spec_shape = tuple(env.action_spec.shape)
    case("env", "rollout before any reset, break_when_any_done=False",
         lambda: env.step(env.rand_action()), "before reset")  # fmt: skip
    env.reset(seed=4)
    for name, seed, c in [
        ("seed as float string", "4.0", "reset seed"), ("seed a set", {3}, "reset seed"),
        ("seed a complex", 1j, "reset seed"), ("seed a nested list", [[1]], "reset seed"),
        ("seed uint64 max", (2**64 - 1), "reset seed"), ("seed -0.0", -0.0, "reset seed"),
        ("seed a float64 tensor", torch.tensor(3.0, dtype=torch.float64), "reset seed"),
        ("seed None-list", [None], "reset seed"), ("seed 2**32 + 1", 2**32 + 1, "reset seed"),
    ]:  # fmt: skip
        case("env", name, lambda s=seed: env.reset(seed=s), c)
    env.reset(seed=4)
    for name, action, c in [
        ("action float16 wrong chunk", torch.zeros(1, 2, 8, dtype=torch.float16), "'action'"),
        ("action one dim", torch.zeros(24), "'action'"),
        ("action complex", torch.zeros(*spec_shape, dtype=torch.complex64), "'action'"),
        ("action -inf", torch.full(spec_shape, -float("inf")), "'action'"),
        ("action int8", torch.zeros(*spec_shape, dtype=torch.int8), "'action'"),
    ]:  # fmt: skip
        td = TensorDict({"action": action} if action.dim() > 1 else {}, [1])
        if action.dim() == 1:
            td.set_non_tensor("action", action)
        case("env", name, lambda td=td: env.step(td), c)
    case(
        "env",
        "scene_seed of float64",
        lambda: env.reset(
            TensorDict({"scene_seed": torch.tensor([1.0], dtype=torch.float64)}, [1])
        ),
        "scene_seed",
    )
    env.close()
    case("env", "rand_step after close", lambda: env.rand_step(), "after close")
    case("env", "set_seed(-3)", lambda: ManiSkillEnv.set_seed(env, -3), "seed")
    case("env", "reset(seed=1) after close", lambda: env.reset(seed=1), "after close")


# ---------------------------------------------------------------------- keys
def key_cases() -> None:
    from torchrl_wamopd.evaluation import policy_fingerprint
    from torchrl_wamopd.evaluation.cache import OutcomeCache
    from torchrl_wamopd.modules.noise_bank import LockedNoiseBank

    def distinct(name, a, b):  # a collision is data mixed silently: "lost"
        record("keys", name, "clear" if a != b else "lost", f"{a!r} vs {b!r}"[:160])

    def seed(task, bank, role):
        return LockedNoiseBank(task, bank).key_seed(seed=0, role=role, chunk_index=0, shape=(1,))

    distinct("bank ('x|y', 'z') vs ('x', 'y|z')", seed("x|y", "z", "r"), seed("x", "y|z", "r"))
    distinct("role holding the bank's separator", seed("T", "b", "r|1"), seed("T", "b|r", "1"))
    distinct("task with trailing separator", seed("T|", "b", "r"), seed("T", "|b", "r"))
    root = TMP / "cache"
    c = OutcomeCache(root)
    c.put("x/y", "z", {"k": {"v": 1}})
    distinct("cache ('x/y','z') vs ('x','y/z')", c.get("x/y", "z", "k"),
             OutcomeCache(root).get("x", "y/z", "k"))  # fmt: skip
    c.put("../../escape", "f", {"k": {"v": 2}})
    escaped = [p for p in TMP.rglob("f.json") if root not in p.parents]
    record("keys", "cache task '../../escape'", "lost" if escaped else "clear", str(escaped))
    distinct("cache env_key 'a' bank 'b' vs ...", OutcomeCache(root, env_key="a,b").unit_key(
        1, "c", {}), OutcomeCache(root, env_key="a").unit_key(1, "b,c", {}))  # fmt: skip

    def policy(cls, child):
        t = type(cls, (torch.nn.Module,), {})
        m = t()
        m.add_module(child, torch.nn.Identity())
        m.register_buffer("w", torch.ones(1))
        return m

    distinct("fingerprint class/buffer boundary", policy_fingerprint(policy("P", "x")),
             policy_fingerprint(policy("Pw", "x")))  # fmt: skip
    a, b = torch.nn.Module(), torch.nn.Module()
    a.register_buffer("w:x", torch.ones(1))
    a.register_buffer("y", torch.ones(1))
    b.register_buffer("w", torch.ones(1))
    b.register_buffer("x:y", torch.ones(1))
    distinct("fingerprint key holding ':'", policy_fingerprint(a), policy_fingerprint(b))


# ---------------------------------------------------------------------- saves / faults
def fault_cases() -> None:
    import safetensors.torch as st

    import torchrl_wamopd.utils.io as io_module
    from torchrl_wamopd.evaluation.result import PairedResult
    from torchrl_wamopd.models import WAMConfig
    from torchrl_wamopd.models import WorldActionTransformer as Net
    from torchrl_wamopd.modules.lora import apply_joint_lora, save_lora_adapters
    from torchrl_wamopd.trainers.config import OPDConfig
    from torchrl_wamopd.utils.io import atomic_dir

    cfg = WAMConfig(num_blocks=1, width=8, num_heads=1, history=1, chunk=1, action_dim=1,
                    latent_channels=1, latent_size=2, proprio_dim=1, patch_size=1)  # fmt: skip

    def snapshot(d: Path):
        return {str(p.relative_to(d)): p.read_bytes() for p in d.rglob("*") if p.is_file()}

    def fault(name, first, second, patch, culprit):
        d = TMP / "faults" / name.replace(" ", "_")
        d.mkdir(parents=True)
        first(d)
        before = snapshot(d)
        undo = patch()
        try:
            case("faults", name, lambda: second(d), culprit,
                 lost=lambda: snapshot(d) != before)  # fmt: skip
        finally:
            undo()

    def setattr_undo(obj, attr, value):
        old = getattr(obj, attr)
        setattr(obj, attr, value)
        return lambda: setattr(obj, attr, old)

    def enospc(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    def eio(*a, **k):
        raise OSError(errno.EIO, "Input/output error")

    def full_after_half(real):
        def write(fd, data):
            real(fd, bytes(data[: len(data) // 2 + 1]))
            raise OSError(errno.ENOSPC, "No space left on device")

        return write

    def save_net(seed):
        def go(d):
            torch.manual_seed(seed)
            Net(cfg).save_pretrained(d)

        return go

    def result(v):
        return PairedResult({"reference": "p", "policies": ["p"]}, [
            {"task": "T", "seed": 1, "bank": 0, "outcomes": {"p": {"success": v}}}])  # fmt: skip

    cases = [
        ("network save: disk full in fsync", save_net(0), save_net(1),
         lambda: setattr_undo(io_module.os, "fsync", enospc), "model.safetensors"),
        ("network save: I/O error on the config replace", save_net(0), save_net(1),
         lambda: _nth_replace(io_module, 2, eio), "config.json"),
        ("network save: serializer raises", save_net(0), save_net(1),
         lambda: setattr_undo(st, "save_file", enospc), "model.safetensors"),
        ("adapters save: disk full", lambda d: save_lora_adapters(
            apply_joint_lora(Net(cfg), rank=1), d / "a.safetensors"),
         lambda d: save_lora_adapters(apply_joint_lora(Net(cfg), rank=1), d / "a.safetensors"),
         lambda: setattr_undo(st, "save_file", enospc), "a.safetensors"),
        ("evaluation record: disk full mid-write", lambda d: result(True).to_json(d / "r.json"),
         lambda d: result(False).to_json(d / "r.json"),
         lambda: setattr_undo(io_module.os, "write", full_after_half(os.write)), "r.json"),
        ("config save: disk full", lambda d: OPDConfig(task="PushCube-v1").save(d / "c.json"),
         lambda d: OPDConfig(task="PushCube-v1", lr=1e-5).save(d / "c.json"),
         lambda: setattr_undo(io_module.os, "write", full_after_half(os.write)), "c.json"),
        ("record of a NaN", lambda d: result(True).to_json(d / "n.json"),
         lambda d: result(float("nan")).to_json(d / "n.json"), lambda: (lambda: None), "n.json"),
        ("folder checkpoint: disk full inside", lambda d: _folder(atomic_dir, d, "old"),
         lambda d: _folder(atomic_dir, d, "new", fail=True), lambda: (lambda: None), "ckpt"),
        ("json of a tensor", lambda d: io_module.atomic_write_json(d / "t.json", {"a": 1}),
         lambda d: io_module.atomic_write_json(d / "t.json", {"a": torch.ones(1)}),
         lambda: (lambda: None), "t.json"),
        ("read-only target folder", lambda d: io_module.atomic_write_text(d / "x.txt", "a"),
         lambda d: io_module.atomic_write_text(d / "x.txt", "b"),
         lambda: setattr_undo(io_module.tempfile, "mkstemp", _eacces), "x.txt"),
    ]  # fmt: skip
    for name, first, second, patch, culprit in cases:
        fault(name, first, second, patch, culprit)


def _eacces(*a, **k):
    raise PermissionError(errno.EACCES, "Permission denied", k.get("dir"))


def _nth_replace(io_module, n, exc):
    real, calls = io_module.os.replace, []

    def replace(src, dst):
        calls.append(dst)
        if len(calls) == n:
            exc()
        return real(src, dst)

    io_module.os.replace = replace
    return lambda: setattr(io_module.os, "replace", real)


def _folder(atomic_dir, d, text, fail=False):
    with atomic_dir(d / "ckpt") as tmp:
        (tmp / "a.txt").write_text(text)
        if fail:
            raise OSError(errno.ENOSPC, "No space left on device")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    groups = {"cli": cli_cases, "checkpoints": checkpoint_cases, "configs": config_cases,
              "env": env_cases, "keys": key_cases, "faults": fault_cases}  # fmt: skip
    parser.add_argument("--only", choices=sorted(groups), action="append")
    parser.add_argument("--verbose", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    for name, fn in groups.items():
        if args.only and name not in args.only:
            continue
        try:
            fn()
        except Exception:  # noqa: BLE001 - a broken group is reported, the rest still run
            record(name, f"{name} group crashed", "unclear", traceback.format_exc()[-300:])
    outcomes = ("clear", "unclear", "silent", "lost")
    print(f"{'class':<12}" + "".join(f"{o:>9}" for o in outcomes) + f"{'total':>8}")
    total = Counter()
    for cls, counts in RESULTS.items():
        total.update(counts)
        row = "".join(f"{counts[o]:>9}" for o in outcomes)
        print(f"{cls:<12}{row}{sum(counts.values()):>8}")
    n = sum(total.values())
    print(f"{'all':<12}" + "".join(f"{total[o]:>9}" for o in outcomes) + f"{n:>8}")
    print(f"clear: {total['clear']} / {n} = {100 * total['clear'] / max(n, 1):.1f} %; "
          f"data lost: {total['lost']}")  # fmt: skip
    for cls, name, outcome, detail in DETAILS:
        if args.verbose or outcome != "clear":
            print(f"  [{outcome}] {cls}: {name} -> {detail}")
    return 1 if total["lost"] else 0


if __name__ == "__main__":
    sys.exit(main())
