"""The campaign's machinery: case registry, outcome classifier, CLI driver, shared fixtures.

A case is a small function registered with :func:`case`. It either

* raises: the exception is classified (``clear`` when it is raised from torchrl_wamopd's
  own code, is a typed refusal and its message names one of the case's culprits;
  ``unclear`` otherwise), or
* returns ``None``: the bad input was accepted (``silent``), or
* returns one of :data:`OUTCOMES` after checking the result itself (fault cases:
  ``resumed`` / ``data_loss``; CLI cases classify their own exit).
"""

from __future__ import annotations

import contextlib
import functools
import io
import os
import subprocess
import sys
import tempfile
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = ROOT / "torchrl_wamopd"
HERE = Path(__file__).resolve().parent
OUTCOMES = ("clear", "unclear", "silent", "data_loss", "resumed")
#: exception types that are never a deliberate refusal, wherever they are raised
NOT_REFUSALS = (AttributeError, AssertionError, NameError, ZeroDivisionError, IndexError,
                RecursionError, UnboundLocalError)  # fmt: skip


@dataclass
class Case:
    name: str
    group: str
    fn: Callable[[], str | None]
    culprits: tuple[str, ...]
    doc: str = ""


CASES: list[Case] = []


def case(group: str, *culprits: str):
    """Register ``fn`` as a case of ``group`` whose error must name one of ``culprits``."""

    def wrap(fn):
        CASES.append(Case(fn.__name__, group, fn, culprits, (fn.__doc__ or "").strip()))
        return fn

    return wrap


@dataclass
class Outcome:
    outcome: str
    detail: str
    error_type: str = ""
    raised_in: str = ""
    extra: dict = field(default_factory=dict)


def _message(exc: BaseException) -> str:
    if isinstance(exc, KeyError) and exc.args:
        return str(exc.args[0])
    return str(exc)


def _raised_in(exc: BaseException) -> str:
    tb = exc.__traceback__
    last = None
    while tb is not None:
        last = tb
        tb = tb.tb_next
    return last.tb_frame.f_code.co_filename if last is not None else ""


def names_culprit(message: str, culprits: tuple[str, ...]) -> bool:
    low = message.lower()
    return any(c.lower() in low for c in culprits)


def classify_exception(exc: BaseException, culprits: tuple[str, ...]) -> Outcome:
    where = _raised_in(exc)
    msg = " ".join(_message(exc).split())[:400]
    path = Path(where).resolve() if where else None
    if path is not None and path.is_relative_to(HERE):  # a bug of the campaign itself
        return Outcome("broken", "".join(traceback.format_exception(exc))[-1500:],
                       type(exc).__name__, where)  # fmt: skip
    project = path is not None and path.is_relative_to(PACKAGE)
    typed = not isinstance(exc, NOT_REFUSALS)
    named = names_culprit(msg, culprits)
    ok = project and typed and named
    why = (
        ""
        if ok
        else (" [raised outside torchrl_wamopd]" if not project else "")
        + (" [untyped]" if not typed else "")
        + ("" if named else " [culprit not named]")
    )
    rel = str(path.relative_to(ROOT)) if path is not None and path.is_relative_to(ROOT) else where
    return Outcome("clear" if ok else "unclear", msg + why, type(exc).__name__, rel)


def run_case(c: Case) -> Outcome:
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            got = c.fn()
    except Exception as exc:  # noqa: BLE001 - classifying it is the point
        return classify_exception(exc, c.culprits)
    if isinstance(got, Outcome):
        return got
    if got is None:
        return Outcome("silent", "accepted without an error")
    if got in OUTCOMES:
        return Outcome(got, "")
    raise ValueError(f"case {c.name} returned {got!r}")


# -- the command line --------------------------------------------------------------------
def classify_cli(rc: int, err: str, culprits: tuple[str, ...]) -> Outcome:
    """rc != 0, no traceback, exactly one ``error:`` line that names a culprit."""
    lines = [ln for ln in err.splitlines() if ln.strip()]
    errors = [ln for ln in lines if "error:" in ln]
    tail = lines[-1] if lines else ""
    if rc == 0:
        return Outcome("silent", f"exit 0; {tail[:200]}")
    if "Traceback (most recent call last)" in err:
        last = [ln for ln in lines if not ln.startswith(" ")][-1:]
        return Outcome("unclear", f"traceback: {' '.join(last)[:300]}", raised_in="cli")
    if len(errors) != 1:
        return Outcome("unclear", f"rc={rc}, {len(errors)} error lines: {tail[:300]}")
    if not names_culprit(errors[0], culprits):
        return Outcome("unclear", f"{errors[0][:300]} [culprit not named]")
    return Outcome("clear", errors[0][:300])


def cli(*argv: str, culprits: tuple[str, ...]) -> Outcome:
    """Run ``wamopd ARGV`` in this process exactly as the console script does
    (``main()`` reading ``sys.argv``); an escaping exception is the traceback a user sees."""
    from torchrl_wamopd.cli import main

    err = io.StringIO()
    old = sys.argv
    sys.argv = ["wamopd", *argv]
    rc = 0
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            rc = main()
    except SystemExit as exc:
        rc = exc.code if isinstance(exc.code, int) else 1
    except Exception:  # noqa: BLE001 - the console script would print this traceback
        err.write(traceback.format_exc())
        rc = 1
    finally:
        sys.argv = old
    return classify_cli(int(rc or 0), err.getvalue(), culprits)


def cli_subprocess(*argv: str, culprits: tuple[str, ...]) -> Outcome:
    """The real console script in a child process (slow: about 15 s on this machine)."""
    env = dict(os.environ, OMP_NUM_THREADS="1")
    env.pop("WAMOPD_DEBUG", None)
    proc = subprocess.run([str(ROOT / ".venv/bin/wamopd"), *argv], capture_output=True,
                          text=True, env=env, timeout=300, cwd=tmp())  # fmt: skip
    return classify_cli(proc.returncode, proc.stderr, culprits)


# -- shared fixtures (built once, on first use) -------------------------------------------
@functools.cache
def _root_tmp() -> Path:
    return Path(tempfile.mkdtemp(prefix="wamopd_campaign2_"))


def tmp() -> Path:
    """A fresh empty folder."""
    return Path(tempfile.mkdtemp(dir=_root_tmp()))


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def json_file(obj) -> Path:
    import json

    return write(tmp() / "cfg.json", json.dumps(obj))


@functools.cache
def tiny_cfg():
    from torchrl_wamopd.models import WAMConfig

    return WAMConfig(num_blocks=1, width=16, num_heads=2, history=2, chunk=2, action_dim=3,
                     latent_channels=2, latent_size=4, proprio_dim=4, task_cond_dim=3,
                     patch_size=2)  # fmt: skip


def tiny_model(sampler: str = "consistency"):
    from torchrl_wamopd.modules import WorldActionModel

    return WorldActionModel(tiny_cfg(), sampler=sampler, video_steps=1, action_steps=1)


def tiny_td(batch: int = 3, **replace):
    import torch
    from tensordict import TensorDict

    c = tiny_cfg()
    data = {
        ("history", "latents"): torch.randn(batch, c.history, 2, 4, 4),
        ("history", "actions"): torch.zeros(batch, c.history, c.chunk, c.action_dim),
        ("history", "mask"): torch.ones(batch, c.history, dtype=torch.bool),
        "proprio": torch.randn(batch, c.proprio_dim),
        "task_cond": torch.zeros(batch, c.task_cond_dim),
    }
    for k, v in replace.items():
        key = tuple(k.split("__")) if "__" in k else k
        if v is None:
            data.pop(key)
        else:
            data[key] = v
    return TensorDict(data, [batch])


def labelled_td(batch: int = 3, **replace):
    """A context as OPDLoss reads it: history + student noise + teacher labels."""
    import torch

    c = tiny_cfg()
    td = tiny_td(batch)
    td["noise", "video"] = torch.randn(batch, c.plan_frames, 2, 4, 4)
    td["noise", "action"] = torch.randn(batch, c.chunk, c.action_dim)
    td["teacher", "video_plan"] = torch.randn(batch, c.plan_frames, 2, 4, 4)
    td["teacher", "action_chunk"] = torch.randn(batch, c.chunk, c.action_dim)
    td["target", "video_plan"] = torch.randn(batch, c.plan_frames, 2, 4, 4)
    td["target", "action_chunk"] = torch.randn(batch, c.chunk, c.action_dim)
    for k, v in replace.items():
        key = tuple(k.split("__")) if "__" in k else k
        if v is None:
            del td[key]
        else:
            td[key] = v
    return td


@functools.cache
def tiny_codec():
    from torchrl_wamopd.models import CodecConfig, FrameAutoencoder

    return FrameAutoencoder(CodecConfig(image_size=16, latent_channels=2, latent_size=4, hidden=4))


@functools.cache
def release():
    from torchrl_wamopd.releases import Release

    return Release.load("PushCube-v1")


@functools.cache
def state_env():
    from torchrl_wamopd.envs import ManiSkillEnv

    return ManiSkillEnv("PushCube-v1", obs_mode="state", action_chunk=2, seed=0)


def fresh_state_env(**kw):
    from torchrl_wamopd.envs import ManiSkillEnv

    return ManiSkillEnv("PushCube-v1", **{"obs_mode": "state", "seed": 0, **kw})
