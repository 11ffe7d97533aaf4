"""A multi-task release: one task-conditioned WAM pair over several tasks (``ReleaseConfig.tasks``).

The stages of :func:`~torchrl_wamopd.trainers.release.release` run once over every
task's data: each task's demonstrations (planned or read exactly as a single-task release
of that task reads them, in ``<demos root>/<task>``) get the task's one-hot appended to
``"task_cond"`` (:func:`~torchrl_wamopd.transforms.task_identity.append_task_identity`)
and their episode ids moved apart, then one codec, one teacher and one student train on
all of them. What is judged is judged per task: screening, plan diagnostics and the
teacher gate run on each task's own env (a multi-task teacher passes only if it passes
on every task), and each model's one deployment temperature is the scale with the most
successes over every task's temperature units together. The card holds the pooled
numbers and, under ``"per_task"``, every task's own.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import torch
from tensordict import TensorDictBase

from torchrl_wamopd.evaluation.plan_quality import PlanRecorder, recorded_diagnostics
from torchrl_wamopd.evaluation.result import PairedResult
from torchrl_wamopd.transforms.task_identity import append_task_identity

__all__ = ["EPISODE_STRIDE", "finish_multitask_release", "load_multitask_demos",
           "multitask_card_lines", "multitask_gate", "multitask_temperatures", "screen_tasks"]  # fmt: skip

#: Episode ids of task ``i`` of a multi-task release are moved up by ``i * EPISODE_STRIDE``
#: so that no two tasks' episodes share an id (history windows and shifts are per episode).
EPISODE_STRIDE = 1_000_000


def task_config(config, task: str):
    """The single-task ``ReleaseConfig`` of one task of a multi-task ``config``."""
    return dataclasses.replace(config, task=task, tasks=None)


def load_multitask_demos(config, demos_root: str | Path, *, progress: bool = True):
    """Every task's demos, each read as its own release reads them, merged into one set.

    Args:
        config: a multi-task ``ReleaseConfig``.
        demos_root: holds one demo folder per task (``<demos_root>/<task>``), made there if
            absent (:func:`~torchrl_wamopd.trainers.release_data.load_demo_data`).

    Returns:
        ``(demos, metadata)``: the macro-steps of every task (``"task_cond"`` widened by
        the one-hot, episode ids ``+ i * EPISODE_STRIDE``) and ``{"tasks": {task: its
        demo metadata}}`` with the planner counts summed.
    """
    from torchrl_wamopd.trainers.release_data import load_demo_data

    parts, metas = [], {}
    for i, task in enumerate(config.tasks):
        demos, meta = load_demo_data(task_config(config, task), Path(demos_root) / task,
                                     progress=progress)  # fmt: skip
        demos = demos.clone()
        if int(demos["episode"].max()) >= EPISODE_STRIDE:
            raise ValueError(f"demos of {task} hold episode ids >= {EPISODE_STRIDE}")
        demos["episode"] = demos["episode"] + i * EPISODE_STRIDE
        append_task_identity(demos, task, config.tasks)
        if ("next", "task_cond") in demos.keys(True, True):
            append_task_identity(demos, task, config.tasks, key=("next", "task_cond"))
        parts.append(demos)
        metas[task] = meta
    dims = {t: p["action"].shape[-1] for t, p in zip(config.tasks, parts)}
    if len(set(dims.values())) != 1:
        raise ValueError(f"the tasks of a multi-task release must share an action dim, got {dims}")
    merged = torch.cat(parts, 0)
    meta = {"tasks": metas}
    for key in ("planner_successes", "planner_failures", "replay_failures"):
        values = [m.get(key) for m in metas.values()]
        meta[key] = None if any(v is None for v in values) else sum(values)
    return merged, meta


def screen_tasks(models, codec, config, *, screen_fn, out_dir: Path, progress: bool = True):
    """Screen ``models`` on every task; returns ``(pooled result, per-task results, plan diagnostics)``.

    ``screen_fn`` is :func:`~torchrl_wamopd.trainers.release.screen_models`. Plan
    diagnostics come from the screening roll-outs, per task and pooled over tasks
    (``{"pooled": {model: ...}, task: {model: ...}}``). Each task's per-unit JSON is
    ``out_dir/screening_<task>.json``; its roll-outs run again every time, since the
    diagnostics need them.
    """
    results, diag = {}, {}
    pooled = {name: PlanRecorder(name, context_keys=m.in_keys) for name, m in models.items()}
    for task in config.tasks:
        recorders = {name: PlanRecorder(name, context_keys=m.in_keys) for name, m in models.items()}

        def record(recorders=recorders, **step):
            recorders[step["policy"]](**step)
            pooled[step["policy"]](**step)

        path = out_dir / f"screening_{task}.json"
        if path.exists():
            path.unlink()
        results[task] = screen_fn(models, codec, task, seeds=config.screening.screening_seeds,
                                  banks=config.screening.screening_banks,
                                  max_macro_steps=config.screening.max_macro_steps, out_path=path,
                                  progress=progress, on_step=record)  # fmt: skip
        diag[task] = {n: recorded_diagnostics(m, recorders[n], codec) for n, m in models.items()}
    diag["pooled"] = {n: recorded_diagnostics(m, pooled[n], codec) for n, m in models.items()}
    return PairedResult.concat(list(results.values())), results, diag


def multitask_gate(results, diag, tasks, *, gate_fn) -> dict:
    """The teacher gate of a multi-task release: :func:`teacher_gate` on every task; all must pass.

    Returns the card's ``"teacher_gate"``: ``passed``, every task's checks named
    ``"<task>: <check>"``, the thresholds and ``"per_task"`` (each task's gate).

    Examples:
        >>> from torchrl_wamopd.trainers.release_rule import teacher_gate
        >>> class R:
        ...     def __init__(self, s): self.s = s
        ...     def success_rate(self, name): return self.s
        >>> d = {"ratio": 0.1, "reliance": {"other_plan_ratio": 9.0}}
        >>> g = multitask_gate({"A": R(1.0), "B": R(0.2)}, {"A": {"teacher": d}, "B": {"teacher": d}},
        ...                    ["A", "B"], gate_fn=teacher_gate)
        >>> g["passed"], g["per_task"]["A"]["passed"], g["checks"]["B: success"]["passed"]
        (False, True, False)
    """
    per_task = {t: gate_fn(results[t].success_rate("teacher"), diag[t]["teacher"]) for t in tasks}
    checks = {f"{t}: {k}": c for t, g in per_task.items() for k, c in g["checks"].items()}
    first = next(iter(per_task.values()))
    return {"passed": all(g["passed"] for g in per_task.values()), "checks": checks,
            "gate": first["gate"], "per_task": per_task}  # fmt: skip


def multitask_temperatures(config, models, env_fns, *, choose_fn, out_dir: Path, fresh: bool,
                           progress: bool = True, env_key: str = "default") -> dict:  # fmt: skip
    """The card's ``"deployment"``: one scale per model over every task's temperature units.

    Each task's units run as a single-task release's do (``choose_fn`` is
    :func:`~torchrl_wamopd.trainers.release_rule.choose_release_temperatures`, with that
    task's env and cache); the successes are summed over tasks and the scale with the
    most wins (ties to the larger). ``"per_task"`` keeps each task's counts.
    """
    from torchrl_wamopd.trainers.release_rule import deployment_temperatures

    per_task = {}
    for task in config.tasks:
        per_task[task] = choose_fn(task_config(config, task), models, env_fns[task],
                                   out_path=out_dir / f"temperatures_{task}.json",
                                   cache_dir=out_dir / "outcome_cache" / task, env_key=env_key,
                                   fresh=fresh, progress=progress)  # fmt: skip
    first = per_task[config.tasks[0]]
    out = {k: v for k, v in first.items() if k != "successes"}
    out["units"] = sum(p["units"] for p in per_task.values())
    if not config.temperature.noise_scales:
        out["successes"] = {}
    else:
        totals = {name: {} for name in models}
        for p in per_task.values():
            for name, by in p["successes"].items():
                for scale, n in by.items():
                    totals[name][scale] = totals[name].get(scale, 0) + n
        counts = {name: {float(s): n for s, n in by.items()} for name, by in totals.items()}
        for name, scale in deployment_temperatures(counts).items():
            out[f"{name}_noise_scale"] = scale
        out["successes"] = totals
    out["per_task"] = {t: p["successes"] for t, p in per_task.items()}
    return out


def per_task_entry(results, diag, gate, tasks, config) -> dict:
    """The card's ``"per_task"``: every task's screening, plan diagnostics and gate."""
    units = len(config.screening.screening_seeds) * len(config.screening.screening_banks)
    out = {}
    for t in tasks:
        r = results[t]
        s = {"units": units, "teacher_success": r.success_rate("teacher"),
             "student_success": r.success_rate("student"),
             "teacher_successes": int(sum(r.outcomes("teacher"))),
             "student_successes": int(sum(r.outcomes("student")))}  # fmt: skip
        s["gap_pp"] = round(100 * (s["teacher_success"] - s["student_success"]), 1)
        out[t] = {"screening": s, "plan_diagnostics": {"seeds": "screening", **diag[t]},
                  "teacher_gate": gate["per_task"][t]}  # fmt: skip
    return out


def multitask_card_lines(card: dict) -> list[str]:
    """Markdown of a multi-task card's per-task screening (``[]`` for a single-task card).

    Examples:
        >>> s = {"units": 10, "teacher_success": 0.9, "student_success": 0.5,
        ...      "teacher_successes": 9, "student_successes": 5, "gap_pp": 40.0}
        >>> card = {"tasks": ["A", "B"], "per_task": {t: {"screening": s,
        ...     "teacher_gate": {"passed": True}} for t in "AB"}}
        >>> multitask_card_lines(card)[4]
        '| A | 90.0 % (9/10) | 50.0 % (5/10) | +40.0 pp | passed |'
    """
    if not card.get("tasks"):
        return []
    lines = [
        f"## Per task ({len(card['tasks'])} tasks, one task-conditioned pair)",
        "",
        "| task | teacher | student | gap | teacher gate |",
        "|---|---|---|---|---|",
    ]
    for t in card["tasks"]:
        e = card["per_task"][t]
        s = e["screening"]
        lines.append(
            f"| {t} | {100 * s['teacher_success']:.1f} % ({s['teacher_successes']}/{s['units']}) | "
            f"{100 * s['student_success']:.1f} % ({s['student_successes']}/{s['units']}) | "
            f"{s['gap_pp']:+.1f} pp | {'passed' if e['teacher_gate']['passed'] else 'FAILED'} |"
        )
    lines.append("")
    from torchrl_wamopd.trainers.release_card import heldout_lines

    for t in card["tasks"]:
        held = heldout_lines({"heldout": card["per_task"][t].get("heldout")})
        if held:
            lines += [f"### {t}", "", *held]
    return lines


def contexts_of_task(contexts: TensorDictBase, task_index: int) -> TensorDictBase:
    """The entries of one task (by its episode-id band, :data:`EPISODE_STRIDE`)."""
    band = contexts["episode"].reshape(-1) // EPISODE_STRIDE
    return contexts[band == task_index]


class _Pooled:
    """Every task's screening units together, for the card's top-level (pooled) numbers."""

    def __init__(self, results):
        self.results = list(results.values())

    def outcomes(self, policy: str) -> list:
        return [x for r in self.results for t in r.tasks for x in r.outcomes(policy, task=t)]

    def success_rate(self, policy: str) -> float:
        out = self.outcomes(policy)
        return sum(bool(x) for x in out) / len(out)


def finish_multitask_release(cfg, *, out_dir: Path, teacher, student, codec, demos, contexts,
                             meta, curves, timings, fresh_temperatures: bool, command: str,
                             progress: bool = True) -> dict:  # fmt: skip
    """Screening, plan diagnostics, gate, temperatures and card of a multi-task release.

    Called by :func:`~torchrl_wamopd.trainers.release.release` once its models exist;
    writes ``card.md`` and (last) ``card.json`` into ``out_dir`` and returns the card.
    """
    import time

    from torchrl_wamopd.evaluation.reliance import input_reliance
    from torchrl_wamopd.evaluation.runner import policy_fingerprint
    from torchrl_wamopd.trainers.release import _wam_env_fn, screen_models
    from torchrl_wamopd.trainers.release_card import card_markdown, model_card
    from torchrl_wamopd.trainers.release_rule import choose_release_temperatures, teacher_gate
    from torchrl_wamopd.utils.io import atomic_write_json, atomic_write_text

    work = out_dir / "work"
    models = {"teacher": teacher, "student": student}
    t = time.time()
    _, results, diag = screen_tasks(models, codec, cfg, screen_fn=screen_models, out_dir=work,
                                    progress=progress)  # fmt: skip
    timings["screening_s"] = round(time.time() - t, 1)
    plain = contexts[: contexts.shape[0] // max(cfg.teacher.augment_copies, 1)]
    reliance = {name: input_reliance(m, plain, seed=cfg.seed) for name, m in models.items()}
    t = time.time()
    env_fns = {task: _wam_env_fn(task, codec, teacher.config, cfg.screening.max_macro_steps)
               for task in cfg.tasks}  # fmt: skip
    deployment = multitask_temperatures(cfg, models, env_fns, choose_fn=choose_release_temperatures,
                                        out_dir=work, fresh=fresh_temperatures, progress=progress,
                                        env_key=policy_fingerprint(codec))  # fmt: skip
    timings["temperature_s"] = round(time.time() - t, 1)
    timings["total_s"] = round(sum(v for k, v in timings.items() if k != "total_s"), 1)
    card = model_card(cfg, command=command, teacher=teacher, student=student, codec=codec,
                      demos=demos, contexts=contexts, demo_metadata=meta, curves=curves,
                      screening=_Pooled(results), input_reliance=reliance,
                      plan_diagnostics=diag["pooled"], wall_time_s=timings)  # fmt: skip
    card["tasks"] = list(cfg.tasks)
    card["screening"]["units"] *= len(cfg.tasks)  # (model_card counts one task's units)
    card["screening"]["pooled_over_tasks"] = list(cfg.tasks)
    card["deployment"] = deployment
    gate = multitask_gate(results, diag, cfg.tasks, gate_fn=teacher_gate)
    card["teacher_gate"] = gate
    card["per_task"] = per_task_entry(results, diag, gate, cfg.tasks, cfg)
    card["data"]["per_task_demos"] = {
        task: int(torch.unique(contexts_of_task(demos, i)["episode"]).numel())
        for i, task in enumerate(cfg.tasks)
    }
    atomic_write_text(out_dir / "card.md", card_markdown(card))
    atomic_write_json(out_dir / "card.json", card)  # last: a card.json means a whole release
    return card
