"""A release's model card: the JSON record (:func:`model_card`) and its Markdown page."""

from __future__ import annotations

import math
import platform
from dataclasses import asdict

import torch
from tensordict import TensorDictBase

from torchrl_wamopd.models import FrameAutoencoder
from torchrl_wamopd.modules import WorldActionModel
from torchrl_wamopd.trainers.config_tree import flat_view
from torchrl_wamopd.trainers.release_config import ReleaseConfig

__all__ = ["CARD_SCHEMA", "card_markdown", "model_card", "plan_diagnostic_lines"]

CARD_SCHEMA = "torchrl_wamopd.model_card/v1"


def model_card(
    config: ReleaseConfig,
    *,
    command: str,
    teacher: WorldActionModel,
    student: WorldActionModel,
    codec: FrameAutoencoder,
    demos: TensorDictBase,
    contexts: TensorDictBase,
    demo_metadata: dict,
    curves: dict,
    screening,
    input_reliance: dict,
    plan_diagnostics: dict,
    wall_time_s: dict,
) -> dict:
    """The model card of a finished release (what ``card.json`` holds).

    Args:
        config: the release's config (stored verbatim as ``"release_config"``).

    Keyword Args:
        command: the command line that made the release.
        teacher: the teacher WAM (its config is the card's ``"model_config"``).
        student: the released one-step student.
        codec: the frame codec.
        demos: the demo macro-steps (``"episode"``, ``"scene_seed"``).
        contexts: the training contexts (all augmented copies).
        demo_metadata: the demos' metadata (planner and replay counts).
        curves: per-stage loss curves (``"codec"``, ``"teacher"``, ``"student"``; any
            may be missing or empty).
        screening: the :class:`~torchrl_wamopd.evaluation.PairedResult` of the
            screening run (policies ``"teacher"`` and ``"student"``).
        input_reliance: :func:`~torchrl_wamopd.evaluation.reliance.input_reliance`
            of each model.
        plan_diagnostics: the video-plan diagnostics of each model.
        wall_time_s: seconds per stage.

    Returns:
        The card: a JSON-ready dict with schema :data:`CARD_SCHEMA`; its
        ``"screening"`` holds both success rates and their gap in pp.
    """
    codec_curve = curves.get("codec") or []
    teacher_curve = curves.get("teacher") or []
    student_curve = curves.get("student") or []
    scene_seeds = sorted({int(s) for s in demos["scene_seed"].reshape(-1).tolist()})
    card = {
        "schema": CARD_SCHEMA,
        "task": config.task,
        "command": command,
        "release_config": config.to_dict(),
        "model_config": asdict(teacher.config),
        "codec_config": asdict(codec.config),
        "teacher_sampler": teacher.sampler_config(),
        "student_sampler": student.sampler_config(),
        "data": {
            "demos": int(torch.unique(demos["episode"]).numel()),
            "demo_transitions": int(demos.shape[0]),
            "training_contexts": int(contexts.shape[0]),
            "demo_scene_seeds": scene_seeds[:1] + scene_seeds[-1:],
            "planner_successes": demo_metadata.get("planner_successes"),
            "planner_failures": demo_metadata.get("planner_failures"),
            "replay_failures": demo_metadata.get("replay_failures"),
            "demo_source": _demo_source(demo_metadata),
        },
        "training": {
            "codec_final_mse": codec_curve[-1] if codec_curve else None,
            "teacher_final_loss": _tail_mean(teacher_curve, 100),
            "student_final_loss": _tail_mean(student_curve, 50),
        },
        "screening": {
            "seeds": list(config.screening.screening_seeds),
            "banks": list(config.screening.screening_banks),
            "units": len(config.screening.screening_seeds) * len(config.screening.screening_banks),
            "teacher_success": screening.success_rate("teacher"),
            "student_success": screening.success_rate("student"),
            "teacher_successes": int(sum(screening.outcomes("teacher"))),
            "student_successes": int(sum(screening.outcomes("student"))),
        },
        "input_reliance": input_reliance,
        "plan_diagnostics": {"seeds": "screening", **plan_diagnostics},
        "wall_time_s": wall_time_s,
        "machine": {
            "python": platform.python_version(),
            "torch": torch.__version__,
            "threads": torch.get_num_threads(),
            "platform": platform.platform(),
        },
    }
    gap = card["screening"]["teacher_success"] - card["screening"]["student_success"]
    card["screening"]["gap_pp"] = round(100 * gap, 1)
    return card


def _demo_source(meta: dict) -> dict:
    """Where the demos came from: the planner, or a trajectory file and its replay fidelity.

    Examples:
        >>> _demo_source({"planner_successes": 3})
        {'type': 'motion_planner'}
        >>> src = {"type": "maniskill_trajectory", "file": "d.h5", "sha256": "ab", "episodes": []}
        >>> sorted(_demo_source({"source": src}))
        ['file', 'sha256', 'type']
    """
    source = meta.get("source")
    if not isinstance(source, dict):
        return {"type": "motion_planner"}
    return {k: v for k, v in source.items() if k != "episodes"}  # (demos.json lists them)


def _tail_mean(curve: list[float], n: int) -> float | None:
    """Mean of the last ``n`` entries of ``curve`` (``None`` for an empty curve).

    Examples:
        >>> _tail_mean([4.0, 1.0, 3.0], 2), _tail_mean([], 50)
        (2.0, None)
    """
    return sum(curve[-n:]) / len(curve[-n:]) if curve else None


def _demo_words(data: dict) -> str:
    """What the card's demos are, in words (planner, or a file and its replay counts).

    Examples:
        >>> _demo_words({})
        'motion-planner demos'
        >>> _demo_words({"demo_source": {"type": "maniskill_trajectory", "file": "d.h5",
        ...     "episodes_tried": 3, "reproduced": 2, "not_reproduced": [], "unsuccessful_in_file": 1}})
        'demos replayed from the ManiSkill trajectory file `d.h5` (2 of 3 episodes tried reproduced; 1 unsuccessful in the file, 0 not reproduced)'
    """
    src = data.get("demo_source") or {}
    if src.get("type") != "maniskill_trajectory":
        return "motion-planner demos"
    return (f"demos replayed from the ManiSkill trajectory file `{src.get('file')}` "
            f"({src.get('reproduced')} of {src.get('episodes_tried')} episodes tried reproduced; "
            f"{src.get('unsuccessful_in_file')} unsuccessful in the file, "
            f"{len(src.get('not_reproduced') or [])} not reproduced)")  # fmt: skip


def _reliance_lines(reliance: dict | None) -> list[str]:
    """Markdown table of a card's ``input_reliance`` (``[]`` for cards without it).

    Examples:
        >>> _reliance_lines({"teacher": {"none": 0.1, "zero_plan": 0.25}})[4:7]
        ['| model | none | zero_plan |', '|---|---|---|', '| teacher | 0.1000 | 0.2500 |']
    """
    if not reliance:
        return []
    names = list(next(iter(reliance.values())))
    return [
        "## Input reliance (normalised action MSE on the un-augmented demo contexts)",
        "",
        "An input the model uses raises the error when it is destroyed "
        "(`torchrl_wamopd.evaluation.input_reliance`).",
        "",
        "| model | " + " | ".join(names) + " |",
        "|---|" + "---|" * len(names),
        *(
            f"| {who} | " + " | ".join(f"{r[n]:.4f}" for n in names) + " |"
            for who, r in reliance.items()
        ),  # fmt: skip
        "",
    ]


def plan_diagnostic_lines(diag: dict | None) -> list[str]:
    """Markdown table of a card's ``plan_diagnostics`` (``[]`` for cards without them).

    Examples:
        >>> d = {"contexts": 40, "plan_mse": 0.02, "copy_mse": 0.05, "mean_frame_mse": 0.1,
        ...      "ratio": 0.4, "reliance": {"other_plan_ratio": 3.1, "real_future_ratio": 2.5,
        ...      "reliance": 2.8}}
        >>> plan_diagnostic_lines({"seeds": "screening", "student": d})[-2]
        '| student | 40 | 0.0200 | 0.0500 | 0.1000 | 0.400 | 3.1 | 1.761 | 2.5 | 2.8 |'
        >>> plan_diagnostic_lines(None)
        []
    """
    if not diag:
        return []
    rows = [(who, d) for who, d in diag.items() if isinstance(d, dict)]
    lines = [
        f"## Video plan diagnostics (closed-loop roll-outs on the {diag.get('seeds', '')} seeds)",
        "",
        "Plan MSE to the real next latent against copying the latest frame "
        "(`evaluation.plan_quality`, target ratio <= 0.5); action change (MSE) under another "
        "context's plan against two action-noise draws (`evaluation.plan_reliance`); its "
        "square root is the RMS plan reliance (target >= 2; 0 = plan ignored).",
        "",
        "| model | contexts | plan MSE | copy MSE | mean-frame MSE | ratio | other-plan change / "
        "noise spread | RMS plan reliance | real-future change / noise spread | reliance |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for who, d in rows:
        r = d.get("reliance", {})
        rms = (
            f"{math.sqrt(max(float(r['other_plan_ratio']), 0.0)):.3f}"
            if "other_plan_ratio" in r
            else ""
        )
        lines.append(
            f"| {who} | {d['contexts']} | {d['plan_mse']:.4f} | {d['copy_mse']:.4f} | "
            f"{d['mean_frame_mse']:.4f} | {d['ratio']:.3f} | {r.get('other_plan_ratio', '')} | "
            f"{rms} | {r.get('real_future_ratio', '')} | {r.get('reliance', '')} |"
        )
    return [*lines, ""]


def deployment_lines(card: dict) -> list[str]:
    """Markdown of a card's teacher gate and deployment temperatures (``[]`` without them).

    Examples:
        >>> card = {"deployment": {"teacher_noise_scale": 1.0, "student_noise_scale": 0.4,
        ...     "units": 20, "seeds": [900100, 900119], "scales": [1.0, 0.4],
        ...     "successes": {"teacher": {"1": 15, "0.4": 14}, "student": {"1": 9, "0.4": 13}}}}
        >>> deployment_lines(card)[5]
        '| student | 0.4 | 9 | 13 |'
        >>> deployment_lines({})
        []
    """
    lines: list[str] = []
    gate = card.get("teacher_gate")
    if gate:
        lines += [
            f"## Teacher gate: {'passed' if gate['passed'] else 'FAILED'}",
            "",
            "| check | value | threshold | passed |",
            "|---|---|---|---|",
            *(f"| {k} | {c['value']} | {c['threshold']} | {'yes' if c['passed'] else 'no'} |"
              for k, c in gate["checks"].items()),
            "",
        ]  # fmt: skip
    dep = card.get("deployment")
    if dep and dep.get("successes"):
        scales = [f"{float(x):g}" for x in dep["scales"]]
        lines += [
            f"## Deployment temperatures ({dep['units']} units, scene seeds "
            f"{dep['seeds'][0]}..{dep['seeds'][-1]})",
            "",
            "| model | deploy at | " + " | ".join(f"successes at {x}" for x in scales) + " |",
            "|---|---|" + "---|" * len(scales),
        ]
        for who, by in dep["successes"].items():
            cells = " | ".join(str(by.get(x, "")) for x in scales)
            lines.append(f"| {who} | {dep[f'{who}_noise_scale']:g} | {cells} |")
        lines.append("")
    return lines


def heldout_lines(card: dict) -> list[str]:
    """Markdown of a card's held-out checks (``card["heldout"]``; ``[]`` without them).

    Examples:
        >>> card = {"heldout": {"units": 160, "seeds": [1000000, 1000079], "banks": [0, 1],
        ...     "success": {"teacher": 0.9, "student": 0.6}, "noise_scales":
        ...     {"teacher": 1.0, "student": 0.4}, "difference": 0.3, "mcnemar_p": 1e-9,
        ...     "ci_low": 0.2, "ci_high": 0.4}}
        >>> heldout_lines(card)[4]
        '| teacher | 1 | 90.0 % |'
    """
    h = card.get("heldout")
    if not h:
        return []
    return [
        f"## Held-out checks ({h['units']} units: scenes {h['seeds'][0]}..{h['seeds'][-1]} x banks "
        f"{h['banks']}; no choice used them)",
        "",
        "| model | noise scale | success |",
        "|---|---|---|",
        *(f"| {who} | {h['noise_scales'][who]:g} | {100 * h['success'][who]:.1f} % |"
          for who in ("teacher", "student")),
        "",
        f"Teacher - student: {100 * h['difference']:+.1f} pp, exact McNemar p = {h['mcnemar_p']:.2g}, "
        f"95 % scene-bootstrap CI [{100 * h['ci_low']:+.1f}, {100 * h['ci_high']:+.1f}] pp.",
        "",
        *plan_diagnostic_lines(h.get("plan_diagnostics")),
    ]  # fmt: skip


def card_markdown(card: dict) -> str:
    """The Markdown model card (``card.md``) of a card (``card.json``).

    Examples:
        >>> from torchrl_wamopd.releases import RELEASED_ROOT
        >>> from torchrl_wamopd.utils.io import read_json
        >>> folder = RELEASED_ROOT / "PushCube-v1"
        >>> md = card_markdown(read_json(folder / "card.json"))
        >>> md.splitlines()[0], md == (folder / "card.md").read_text()
        ('# Released WAM pair: PushCube-v1', True)
    """
    s = card["screening"]
    cfg = flat_view(card["release_config"])
    from torchrl_wamopd.trainers.release_multitask import multitask_card_lines

    title = " + ".join(card["tasks"]) if card.get("tasks") else card["task"]
    pooled = " (pooled over tasks)" if card.get("tasks") else ""
    lines = [
        f"# Released {'multi-task ' if card.get('tasks') else ''}WAM pair: {title}",
        "",
        f"Made by: `{card['command']}`",
        "",
        f"| | success on screening seeds{pooled} | units |",
        "|---|---|---|",
        f"| teacher (Euler {card['teacher_sampler']['video_steps']}/{card['teacher_sampler']['action_steps']} steps) "
        f"| {100 * s['teacher_success']:.1f}% ({s['teacher_successes']}/{s['units']}) | {s['units']} |",
        f"| released student (one step) | {100 * s['student_success']:.1f}% ({s['student_successes']}/{s['units']}) "
        f"| {s['units']} |",
        "",
        f"Teacher - student gap: {s['gap_pp']:+.1f} pp.",
        "",
        "## Data",
        "",
        f"- {card['data']['demos']} {_demo_words(card['data'])} ({card['data']['demo_transitions']} macro-steps of "
        f"{cfg['action_chunk']} actions), {card['data']['training_contexts']} training contexts "
        f"({cfg['augment_copies']} copies, +-{cfg['pixel_shift']} px shift).",
        f"- Teacher: flow matching, {cfg['teacher_steps']} steps x batch {cfg['teacher_batch_size']}.",
        f"- Student: consistency distillation, fixed budget {cfg['student_steps']} steps x batch "
        f"{cfg['student_batch_size']}.",
        f"- Screening seeds {s['seeds'][0]}..{s['seeds'][-1]}, banks {s['banks']}.",
        "",
        *multitask_card_lines(card),
        *deployment_lines(card),
        *_reliance_lines(card.get("input_reliance")),
        *plan_diagnostic_lines(card.get("plan_diagnostics")),
        *heldout_lines(card),
        "## Wall time (s)",
        "",
        "| " + " | ".join(card["wall_time_s"]) + " |",
        "|" + "---|" * len(card["wall_time_s"]),
        "| " + " | ".join(str(v) for v in card["wall_time_s"].values()) + " |",
        "",
    ]
    return "\n".join(lines)
