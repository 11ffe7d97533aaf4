"""The cost of the checks at the door (layout, kind, NaN / inf) on the hot path, one run.

Times two hot paths with the checks as shipped and with them turned off, interleaved
repetition by repetition (the variants' order rotates) in one process on one thread:

- the deployment policy forward: :class:`~torchrl_wamopd.modules.WAMPolicy` around the
  one-step student (plan, then act), batch ``--batch``, fresh noise written into the td
  and read back (the collector's path; paired evaluation feeds the noise the same way);
- one OPD step's loss: :class:`~torchrl_wamopd.objectives.OPDLoss` forward + backward on
  the JointLoRA'd student, batch ``--opd-batch``, teacher labels and noise given.

Variants: ``checked`` (as shipped), ``no-finite`` (layout and kind still checked, the
NaN / inf scans skipped) and ``unchecked`` (every input check a no-op). The checks are
turned off by patching the functions inside this script only; the package has no
switch. Prints the median of each variant, the ratios checked / unchecked and
checked / no-finite, the time spent inside the checks themselves (measured directly, a
figure the machine's load hardly moves) and PASS / FAIL against ``--target`` (the
checked / unchecked ratio of both paths, default 1.05).

    .venv/bin/python benchmarks/input_checks.py                   # the release-sized model
    .venv/bin/python benchmarks/input_checks.py --tiny --repeats 3  # smallest (the test's)

Threads default to 1: on a shared 2-core machine two intra-op threads spin against other
jobs and run ~10x slower than one.
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import time
from collections.abc import Callable, Iterator

import torch
from tensordict import TensorDict

import torchrl_wamopd.modules.world_action_model as wam_module
import torchrl_wamopd.objectives.opd as opd_module
from torchrl_wamopd.models import WAMConfig
from torchrl_wamopd.modules import WAMPolicy, WorldActionModel, apply_joint_lora
from torchrl_wamopd.objectives import OPDLoss

VARIANTS = ("checked", "no-finite", "unchecked")
TINY = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=2, action_dim=3,
                 latent_channels=2, latent_size=4, proprio_dim=4, task_cond_dim=3)  # fmt: skip

#: ``cpu``: the calling thread's CPU time. With one torch thread the forward and the
#: backward (autograd runs CPU work on the calling thread) are all on it, and time the
#: scheduler gives other jobs is not counted: on a loaded machine the wall clock of a
#: 2 ms call swings by 10x, its CPU time by a few percent.
CLOCKS = {"cpu": time.thread_time, "wall": time.perf_counter}

_SHIPPED = {"check_tensor": wam_module.check_tensor, "_check_label": opd_module._check_label}


def _label_without_finite(value, key, shape):
    """OPDLoss's label check, the NaN / inf scan left out (layout and kind kept)."""
    opd_module._check_layout(value, key, shape)
    if not value.is_floating_point():
        raise TypeError(f"OPDLoss: {key!r} must be a float tensor, got {value.dtype}")
    return value.float()


def _replacements(variant: str) -> dict[str, Callable]:
    """The check functions a variant runs (``checked``: the shipped ones)."""
    check, label = _SHIPPED["check_tensor"], _SHIPPED["_check_label"]
    if variant == "checked":
        return {"check_tensor": check, "_check_label": label}
    if variant == "no-finite":
        return {
            "check_tensor": lambda value, name, **kw: check(value, name, **{**kw, "finite": False}),
            "_check_label": _label_without_finite,
        }
    return {
        "check_tensor": lambda value, name, **kw: value,
        "_check_label": lambda value, key, shape: value.float(),
    }


@contextlib.contextmanager
def checks(variant: str) -> Iterator[None]:
    """Run the block with ``variant``'s checks in the model and the loss modules."""
    repl = _replacements(variant)
    wam_module.check_tensor = repl["check_tensor"]
    opd_module._check_label = repl["_check_label"]
    try:
        yield
    finally:
        wam_module.check_tensor = _SHIPPED["check_tensor"]
        opd_module._check_label = _SHIPPED["_check_label"]


@contextlib.contextmanager
def timed_checks(spent: list[float], clock: Callable[[], float]) -> Iterator[None]:
    """Run the block with the shipped checks, adding the seconds spent inside them to ``spent``."""

    def clocked(fn):
        def inner(*args, **kwargs):
            t0 = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                spent[0] += clock() - t0

        return inner

    wam_module.check_tensor = clocked(_SHIPPED["check_tensor"])
    opd_module._check_label = clocked(_SHIPPED["_check_label"])
    try:
        yield
    finally:
        wam_module.check_tensor = _SHIPPED["check_tensor"]
        opd_module._check_label = _SHIPPED["_check_label"]


def make_inputs(cfg: WAMConfig, n: int, seed: int) -> TensorDict:
    """``n`` synthetic contexts: the policy's history keys."""
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            ("history", "latents"): torch.randn(n, cfg.history, *cfg.latent_shape, generator=g),
            ("history", "actions"): 0.05
            * torch.randn(n, cfg.history, cfg.chunk, cfg.action_dim, generator=g),
            ("history", "mask"): torch.ones(n, cfg.history, dtype=torch.bool),
            "proprio": torch.randn(n, cfg.proprio_dim, generator=g),
            "task_cond": torch.randn(n, cfg.task_cond_dim, generator=g),
        },
        [n],
    )


def make_package(student: WorldActionModel, n: int, seed: int) -> TensorDict:
    """``n`` OPD contexts: history, the noise the student consumed, teacher labels."""
    g = torch.Generator().manual_seed(seed)
    td = make_inputs(student.config, n, seed)
    WAMPolicy(student, generator=g, fresh_noise=True)(td)
    td.set(("teacher", "video_plan"), td["video_plan"] + 0.1 * torch.randn_like(td["video_plan"]))
    td.set(("teacher", "action_chunk"), td["action_chunk"] + 0.1)
    td.set(("noise", "flow"), torch.randn(td["action_chunk"].shape, generator=g))
    return td


def hot_paths(student, policy_td, package) -> dict[str, Callable[[], None]]:
    """``name -> call``: one deployment policy forward, one OPD loss forward + backward."""
    policy = WAMPolicy(student, generator=torch.Generator().manual_seed(0), fresh_noise=True)
    loss_fn = OPDLoss(student, video_coeff=1.0, action_coeff=1.0, flow_coeff=0.2)
    params = [p for p in student.parameters() if p.requires_grad]

    def act():
        policy(policy_td.clone())

    def opd_step():
        out = loss_fn(package)
        total = out["loss_video"] + out["loss_action"] + out["loss_flow"]
        for p in params:
            p.grad = None
        total.backward()

    return {"policy forward": act, "OPD forward + backward": opd_step}


def measure(
    paths: dict[str, Callable[[], None]], repeats: int, clock: Callable[[], float]
) -> dict[str, dict[str, float]]:
    """Median seconds per call of each path under each variant, interleaved repetitions."""
    times = {name: {v: [] for v in VARIANTS} for name in paths}
    for call in paths.values():
        for v in VARIANTS:  # warm-up: allocator, autograd caches, patched code paths
            with checks(v):
                call()
    for r in range(repeats):
        order = VARIANTS[r % len(VARIANTS) :] + VARIANTS[: r % len(VARIANTS)]
        for name, call in paths.items():
            for v in order:
                with checks(v):
                    t0 = clock()
                    call()
                    times[name][v].append(clock() - t0)
    return {name: {v: statistics.median(t) for v, t in per.items()} for name, per in times.items()}


def inside_checks(
    paths: dict[str, Callable[[], None]], calls: int, clock: Callable[[], float]
) -> dict[str, float]:
    """Seconds per call spent inside the shipped checks themselves (direct measurement)."""
    out = {}
    for name, call in paths.items():
        spent = [0.0]
        with timed_checks(spent, clock):
            for _ in range(calls):
                call()
        out[name] = spent[0] / calls
    return out


def main(argv: list[str] | None = None) -> dict[str, float]:
    """Run the measurement, print it, and return the headline numbers.

    Args:
        argv: command-line arguments (``None``: ``sys.argv``).

    Returns:
        ``{"<path> ratio": checked / unchecked, "<path> ratio no-finite": checked /
        no-finite, "<path> checks_s": seconds inside the checks per call, ...,
        "passed": 1.0 or 0.0}`` with ``<path>`` ``"policy"`` and ``"opd"``.
    """
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=30, help="interleaved repetitions")
    p.add_argument("--batch", type=int, default=1, help="policy batch (1: one env)")
    p.add_argument("--opd-batch", type=int, default=4, help="OPD minibatch")
    p.add_argument("--target", type=float, default=1.05, help="max checked / unchecked ratio")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--clock", choices=sorted(CLOCKS), default="cpu",
                   help="cpu: this thread's CPU time (steady on a loaded machine); wall")  # fmt: skip
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tiny", action="store_true", help="a 1-block width-32 model (tests)")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    if args.tiny:
        cfg = TINY
    else:
        from torchrl_wamopd.trainers.release import ReleaseConfig

        cfg = ReleaseConfig().model_config()
    student = WorldActionModel(cfg, sampler="consistency", video_steps=1, action_steps=1)
    apply_joint_lora(student, rank=8)
    paths = hot_paths(student, make_inputs(cfg, args.batch, args.seed),
                      make_package(student, args.opd_batch, args.seed + 1))  # fmt: skip
    print(f"model: {cfg}")
    print(f"parameters {student.network.num_parameters():,}; policy batch {args.batch}, OPD "
          f"batch {args.opd_batch}; torch threads {args.threads}; {args.repeats} interleaved "
          f"repetitions; clock: {args.clock} time")  # fmt: skip
    clock = CLOCKS[args.clock]
    medians = measure(paths, args.repeats, clock)
    inside = inside_checks(paths, max(3, args.repeats // 3), clock)
    res: dict[str, float] = {}
    passed = True
    for (name, med), short in zip(medians.items(), ("policy", "opd")):
        ratio = med["checked"] / med["unchecked"]
        ratio_nf = med["checked"] / med["no-finite"]
        share = inside[name] / med["checked"]
        ok = ratio <= args.target
        passed &= ok
        print(f"{name}: median checked {med['checked'] * 1e3:8.2f} ms, no-finite "
              f"{med['no-finite'] * 1e3:8.2f} ms, unchecked {med['unchecked'] * 1e3:8.2f} ms")  # fmt: skip
        print(f"  ratio checked / unchecked {ratio:.3f}x, checked / no-finite {ratio_nf:.3f}x; "
              f"inside the checks {inside[name] * 1e6:.0f} us per call ({share:.2%} of the "
              f"checked median) -> {'PASS' if ok else 'FAIL'} (target <= {args.target:.2f}x)")  # fmt: skip
        res.update({f"{short} ratio": ratio, f"{short} ratio no-finite": ratio_nf,
                    f"{short} checks_s": inside[name]})  # fmt: skip
    print(f"input checks on the hot path: {'PASS' if passed else 'FAIL'}")
    res["passed"] = float(passed)
    return res


if __name__ == "__main__":
    main()
