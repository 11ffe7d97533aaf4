"""The ``wamopd`` sub-commands' bodies; :mod:`torchrl_wamopd.cli` parses and dispatches.

Their options are in :mod:`torchrl_wamopd.cli.flags`.

Each ``_cmd_*`` receives the parsed, validated arguments (see
:func:`torchrl_wamopd.cli.resolve_config`) and returns the exit status.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from torchrl_wamopd.cli.flags import (
    compare_config_from_args,
    opd_config_from_args,
    ppo_config_from_args,
    release_config_from_args,
    student_ppo_config_from_args,
)
from torchrl_wamopd.cli.flags_base import is_trajectory_file
from torchrl_wamopd.utils.io import atomic_write_json

#: ``args`` entries that are not part of a command's config (run control, plumbing).
_NOT_CONFIG = ("command", "func", "resolve", "config", "out", "resume", "overwrite",
               "print_config", "no_progress", "argv", "workers", "video", "cache")  # fmt: skip


def _write_config(out: Path, args: argparse.Namespace, **extra) -> None:
    """``command.json`` (atomically): the flags, the resolved config and ``argv``."""
    data = {k: v for k, v in vars(args).items() if k not in ("func", "resolve")}
    data = {k: v for k, v in data.items() if not k.startswith("_")}
    data.update(extra)
    data["argv"] = sys.argv
    resolved = getattr(args, "_resolved", None)
    if resolved is not None:
        data["resolved_config"] = resolved
    atomic_write_json(out / "command.json", data, default=str)


def _print(obj) -> None:
    print(json.dumps(obj, indent=2, default=str))


def _cmd_smoke(args: argparse.Namespace) -> int:
    """Build a ManiSkill task with CPU rendering, roll it out and save a frame."""
    import gymnasium as gym
    import mani_skill.envs  # noqa: F401  (registers the tasks)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    env = gym.make(
        args.task,
        obs_mode="rgb",
        render_backend="cpu",
        sensor_configs=dict(width=args.image_size, height=args.image_size),
    )
    obs, _ = env.reset(seed=args.seed)
    gen = torch.Generator().manual_seed(args.seed)
    low = torch.as_tensor(env.action_space.low)
    high = torch.as_tensor(env.action_space.high)
    total_reward = 0.0
    for _ in range(args.steps):
        action = low + (high - low) * torch.rand(low.shape, generator=gen)
        obs, reward, terminated, truncated, info = env.step(action)
        total_reward += float(reward.sum())
    frame = obs["sensor_data"]["base_camera"]["rgb"][0].cpu().numpy()
    env.close()
    path = out / "frame.png"
    plt.imsave(path, frame)
    summary = {
        "task": args.task,
        "steps": args.steps,
        "seed": args.seed,
        "return": total_reward,
        "success": bool(info["success"].any()),
        "frame": str(path),
        "frame_shape": list(frame.shape),
        "frame_std": float(frame.std()),
        "wall_s": round(time.time() - t0, 2),
    }
    atomic_write_json(out / "summary.json", summary)
    _print(summary)
    return 0


def _cmd_demos(args) -> int:
    from torchrl_wamopd.envs.demos import generate_demos, read_demo_metadata

    cfg = release_config_from_args(args)
    out = Path(args.out)
    generate_demos(
        cfg.task,
        cfg.demos.num_demos,
        out_dir=out,
        action_chunk=cfg.action_chunk,
        image_size=cfg.image_size,
        seed=cfg.demos.demo_seed,
    )
    _print(read_demo_metadata(out))
    return 0


def _cmd_ppo_demos(args) -> int:
    from torchrl_wamopd.baselines.ppo_demos import record_ppo_demos

    info = record_ppo_demos(args.expert, args.out, num_episodes=args.num_episodes,
                            first_seed=args.first_seed, max_attempts=args.max_attempts,
                            max_steps=args.max_steps, overwrite=args.overwrite)  # fmt: skip
    _print({k: v for k, v in info.items() if k != "seeds"})
    return 0


def _demos_folder(args) -> str | None:
    """``--demos`` as a demonstrations folder (``None`` for a ManiSkill trajectory ``.h5``)."""
    demos = getattr(args, "demos", None)
    return None if is_trajectory_file(demos) else demos


def _stage_inputs(args):
    """A release stage's config, output folder (its config written) and demos."""
    from torchrl_wamopd.trainers.release import load_demo_data

    cfg = release_config_from_args(args)
    out = Path(args.out)
    _write_config(out, args, release_config=cfg.to_dict())
    # (a trajectory file's episodes are replayed into OUT/work/demos, as release does)
    folder = _demos_folder(args)
    demos, _ = load_demo_data(cfg, out / "work" / "demos" if folder is None else folder)
    return cfg, out, demos


def _cmd_train_codec(args) -> int:
    from torchrl_wamopd.trainers.release import train_codec

    cfg, out, demos = _stage_inputs(args)
    codec, curve = train_codec(cfg, demos)
    codec.save_pretrained(out / "codec")
    _print({"codec": str(out / "codec"), "mse_per_epoch": curve})
    return 0


def _cmd_train_teacher(args) -> int:
    from torchrl_wamopd.models import FrameAutoencoder
    from torchrl_wamopd.trainers.release import demo_contexts, train_teacher

    cfg, out, demos = _stage_inputs(args)
    codec = FrameAutoencoder.from_pretrained(args.codec)
    teacher, curve = train_teacher(cfg, demo_contexts(cfg, demos, codec))
    teacher.save_pretrained(out / "teacher")
    _print({"teacher": str(out / "teacher"), "final_loss": sum(curve[-100:]) / len(curve[-100:])})
    return 0


def _cmd_distill_student(args) -> int:
    from torchrl_wamopd.models import FrameAutoencoder
    from torchrl_wamopd.modules import WorldActionModel
    from torchrl_wamopd.trainers.release import demo_contexts, train_student

    cfg, out, demos = _stage_inputs(args)
    codec = FrameAutoencoder.from_pretrained(args.codec)
    teacher = WorldActionModel.from_pretrained(args.teacher)
    student, curve = train_student(cfg, teacher, demo_contexts(cfg, demos, codec))
    student.save_pretrained(out / "student")
    _print({"student": str(out / "student"), "steps": len(curve)})
    return 0


def _cmd_release(args) -> int:
    from torchrl_wamopd.trainers.release import release

    cfg = release_config_from_args(args)
    card = release(cfg, out_dir=args.out, demos_dir=_demos_folder(args), command=" ".join(sys.argv))
    _print(card["screening"])
    return 0


def _cmd_opd(args) -> int:
    from torchrl_wamopd.workflows import opd_from_release

    cfg = opd_config_from_args(args)
    out = Path(args.out)
    main = int(os.environ.get("RANK", "0")) == 0  # under torchrun, rank 0 writes and prints
    if main:
        _write_config(out, args, opd_config=cfg.to_dict())
    _, summary = opd_from_release(cfg, out_dir=out, release_path=args.release, resume=args.resume)
    if main:
        _print(summary)
    return 0


def _cmd_eval(args) -> int:
    import torch

    from torchrl_wamopd.cli.resolve import eval_config
    from torchrl_wamopd.evaluation import PairedResult, paired_evaluate, write_report
    from torchrl_wamopd.modules import WAMPolicy
    from torchrl_wamopd.releases import Release
    from torchrl_wamopd.workflows import cached_policies, load_adapted, save_plan_strips, wam_spec

    cfg = eval_config(args)
    rel = Release.load(cfg.task, path=cfg.release)
    student, teacher, codec = rel.student, rel.teacher, rel.codec
    horizon = cfg.max_macro_steps or rel.horizon
    models = {"teacher": teacher, "released": student}
    for name, path in cfg.adapter_paths().items():
        models[name] = load_adapted(cfg.task, path, release_path=cfg.release)
    plan_policy = next((n for n in models if n not in ("teacher", "released")), "released")
    # each policy at the card's deployment temperature; --noise-scales adds NAME@S variants
    deploy = {n: rel.noise_scale("teacher" if n == "teacher" else "student") for n in models}
    policies = {n: WAMPolicy(m, noise_scale=deploy[n]) for n, m in models.items()}
    variants = {}  # student -> {scale: its policy's name}; the teacher stays at its scale
    for name in [n for n in models if n != "teacher"]:
        scales = sorted({deploy[name], *cfg.noise_scales}, reverse=True)
        variants[name] = {sc: name if sc == deploy[name] else f"{name}@{sc:g}" for sc in scales}
        for sc, key in variants[name].items():
            if key != name:
                policies[key] = WAMPolicy(models[name], noise_scale=sc)
    seeds = cfg.seeds
    out = Path(args.out)
    _write_config(out, args)
    randomize = cfg.randomize_spec()
    # every task of a multi-task release unless --tasks names some; each its own units
    tasks = list(cfg.tasks or (rel.tasks if len(rel.tasks) > 1 else [cfg.task]))
    results, specs = [], {}
    for task in tasks:
        if randomize is not None:
            randomize.check_task(task)
        specs[task] = spec = wam_spec(task, codec, teacher.config, seeds=seeds, banks=list(cfg.banks),
                                      max_macro_steps=horizon, workers=args.workers,
                                      cache_dir=args.cache, randomize=randomize)  # fmt: skip
        # with a cache, the models that run keep their own resumable file beside the report
        stem = "paired" if args.cache is None else "paired_run"
        run_file = out / (f"{stem}.json" if len(tasks) == 1 else f"{stem}_{task}.json")
        with torch.no_grad():
            results.append(paired_evaluate(policies, spec, reference="released", out_path=run_file,
                                           cached=cached_policies(policies, spec)))  # fmt: skip
    result = results[0] if len(results) == 1 else PairedResult.concat(results)
    write_report(result, out)
    for task in tasks:  # (the strips' file names carry the task)
        save_plan_strips(policies[plan_policy], plan_policy, specs[task], codec=codec,
                         teacher=teacher, out_dir=out)  # fmt: skip
    if args.video:
        from torchrl_wamopd.evaluation.video import record_model_videos

        for task in tasks:
            where = out / "videos" if len(tasks) == 1 else out / "videos" / task
            videos = record_model_videos(task, models, codec, seeds=seeds, banks=list(cfg.banks),
                                         num_units=args.video, out_dir=where,
                                         max_macro_steps=horizon, randomize=randomize)  # fmt: skip
            print(f"{len(videos)} videos in {where}")
    print(result.to_markdown())
    if cfg.noise_scales:
        _write_temperatures(out, result, variants, cfg.split)
    return 0


def _write_temperatures(out: Path, result, variants: dict, split: str) -> None:
    """``temperatures.json``: each student's successes by scale and the scale chosen.

    ``variants`` maps each student to ``{scale: the name it was evaluated under}``. A
    multi-task result counts every task's units (one scale per model, as a release's).
    """
    from torchrl_wamopd.evaluation import choose_noise_scale

    table = {}
    for name, keys in variants.items():
        wins = {sc: sum(bool(x) for t in result.tasks for x in result.outcomes(key, task=t))
                for sc, key in keys.items()}  # fmt: skip
        table[name] = {"successes": {f"{sc:g}": w for sc, w in wins.items()},
                       "chosen": choose_noise_scale(wins)}  # fmt: skip
        print(f"{name}: " + ", ".join(f"{w} at {sc:g}" for sc, w in wins.items())
              + f" -> deploy at {table[name]['chosen']:g}")  # fmt: skip
    if split != "screening":
        print("(chosen on held-out units: choose with --split screening, then report held-out)")
    atomic_write_json(out / "temperatures.json", {"split": split, "rule":
                      "most successes, a tie to the larger scale", "students": table})  # fmt: skip


def _cmd_quickstart(args) -> int:
    from torchrl_wamopd.cli.resolve import quickstart_config
    from torchrl_wamopd.workflows import quickstart

    cfg = quickstart_config(args)
    out = Path(args.out)
    _write_config(out, args)
    summary = quickstart(
        cfg.task,
        out_dir=out,
        num_seeds=cfg.num_seeds,
        banks=list(cfg.banks),
        modes=cfg.modes,
        release_path=cfg.release,
        opd_overrides=cfg.opd_overrides(),
        max_macro_steps=cfg.max_macro_steps,
        workers=args.workers,
    )
    print((out / "report" / "paired.md").read_text())
    print("gap recovery:", json.dumps(summary["gap_recovery"]))
    for name, d in summary["disagreement"].items():
        if d is not None:
            print(f"{name}: on-policy action disagreement on the screening roll-outs "
                  f"{d['action_before']:.4g} (released) -> {d['action_after']:.4g} "
                  f"(iteration {d['iteration']}, {d['action_ratio']:.2f}x)")  # fmt: skip
    print(f"report: {out / 'report'}  (paired.md, paired.json, paired.png, plan_strips/)")
    print(f"wall time: {summary['wall_s']} s")
    return 0


def _print_ppo_summary(summary: dict) -> None:
    _print({k: v for k, v in summary.items() if k != "history"})


def _cmd_ppo(args) -> int:
    """Trains PPO from scratch; prints the summary (without its history)."""
    from torchrl_wamopd.baselines.ppo import train_ppo

    summary = train_ppo(
        ppo_config_from_args(args),
        out_dir=args.out,
        resume=args.resume,
        progress=not args.no_progress,
    )
    _print_ppo_summary(summary)
    return 0


def _cmd_ppo_student(args) -> int:
    """PPO post-training of the released student (budgets in env control steps)."""
    from torchrl_wamopd.baselines.ppo_student import train_student_ppo
    from torchrl_wamopd.releases import Release

    cfg = student_ppo_config_from_args(args)
    rel = Release.load(cfg.task, path=args.release)
    summary = train_student_ppo(
        cfg,
        student=rel.student,
        codec=rel.codec,
        out_dir=args.out,
        resume=args.resume,
        progress=not args.no_progress,
        budget_unit="env_steps",
    )
    _print_ppo_summary(summary)
    return 0


def _cmd_compare(args) -> int:
    from torchrl_wamopd.compare import print_summary, run_comparison

    out = Path(args.out)
    record = run_comparison(
        compare_config_from_args(args),
        out_dir=out,
        progress=not args.no_progress,
        command="wamopd " + " ".join(sys.argv[1:]),
    )
    _write_config(out, args)  # after the run: compare.json refuses another config first
    print_summary(record, out)
    return 0
