"""Screening, on-policy disagreement and checkpoint selection of :class:`OPDTrainer`.

After every iteration the student is rolled out on the screening split (scene seeds
disjoint from the held-out ones; default 10 scenes x 2 banks). One roll-out serves
both measurements: screening success / progress, and the on-policy disagreement of
the student's executed chunks with the teacher's mean of ``K`` draws on exactly the
contexts the student visited (:func:`~torchrl_wamopd.evaluation.on_policy_disagreement`).
The released student is measured the same way before the first update (history
entry ``iteration = 0``), so every run reports before and after. Its adapters are
kept in ``checkpoints/start/`` and, with ``OPDConfig.screening.selection_includes_start``
(the default), it is a candidate of the rule like every trained iteration: when no
update measures better on the screening roll-outs, the run selects the released
student rather than the least bad change.

The checkpoint is then chosen by the predeclared rule named by ``OPDConfig.screening.selection``:
``"disagreement"`` applies :func:`~torchrl_wamopd.evaluation.select_checkpoint`
(lowest action disagreement; ties within 5 % broken by screening success on at
least 10 scenes x 2 banks); ``"screening"`` is the paper's order (success, progress,
calibration loss).
"""

from __future__ import annotations

import math
import os
import shutil
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase

from torchrl_wamopd.evaluation.selection import Candidate, SelectionRule, select_checkpoint
from torchrl_wamopd.modules import WAMPolicy, WorldActionModel
from torchrl_wamopd.trainers.config import OPDConfig
from torchrl_wamopd.utils.io import atomic_write_json

__all__ = ["CheckpointSelector", "Screener"]


class Screener:
    """Screening roll-outs, on-policy disagreement and calibration terms of the student.

    Args:
        student: the student WAM (screened with its adapters as they are).
        teacher: the teacher WAM (the disagreement's reference).
        env_fn: factory of the env a WAM policy runs in.

    Keyword Args:
        config: the run's :class:`~torchrl_wamopd.trainers.OPDConfig` (screening seeds,
            banks and episode length, the selection rule's measurements).
        loss_module: the OPD loss (the calibration terms).
        enabled: roll out on the screening split (``False``: only calibration terms).

    The control steps of the screening roll-outs are counted in :attr:`env_steps`.
    """

    def __init__(
        self,
        student: WorldActionModel,
        teacher: WorldActionModel,
        env_fn: Callable[[], Any],
        *,
        config: OPDConfig,
        loss_module: torch.nn.Module,
        enabled: bool = True,
    ):
        self.student, self.teacher, self.env_fn = student, teacher, env_fn
        self.config = config
        self.loss_module = loss_module
        self.enabled = enabled
        self.env_steps = 0  # control steps of screening roll-outs

    @property
    def rolls_out(self) -> bool:
        """Whether :meth:`screen` rolls the student out (enabled, with screening seeds)."""
        return bool(self.enabled and self.config.screening.screening_seeds)

    def calibration_terms(self, calibration: TensorDictBase | None) -> dict[str, float] | None:
        """Each ``loss_*`` term of the OPD loss on the labelled ``calibration`` contexts.

        Logged apart because the sum hides them: on PullCube-v1 the video term was 97 %
        of it and hid a 25 % drop of the action term. ``None`` without a calibration set.
        """
        if calibration is None:
            return None
        with torch.no_grad():
            out = self.loss_module(calibration.clone())
        return {k: float(v) for k, v in out.items() if k.startswith("loss_")}

    def screen(self, calibration: TensorDictBase | None = None) -> dict[str, Any]:
        """Screening success / progress, on-policy disagreement and calibration terms.

        Returns a flat dict of numbers (``None`` where not measured): ``success``,
        ``progress``, ``action_disagreement``, ``plan_disagreement``, ``action_floor``
        (the teacher's spread across its ``K`` draws divided by ``K``; ``None`` at ``K = 1``),
        ``screening_successes`` / ``_scenes`` / ``_banks``, ``calibration_loss`` and
        ``calibration_loss_*`` per term.
        """
        from torchrl_wamopd.evaluation import PairedSpec, on_policy_disagreement, paired_evaluate

        c = self.config
        res: dict[str, Any] = {"success": None, "progress": None}
        if self.rolls_out:
            common = dict(
                seeds=list(c.screening.screening_seeds),
                max_macro_steps=c.screening_episode_steps,
                task=c.task,
            )
            if c.screening.selection == "disagreement":
                shared = c.screening.disagreement_noise == "shared"
                d = on_policy_disagreement(
                    self.student, self.teacher, self.env_fn, banks=list(c.screening.screening_banks),
                    num_teacher_draws=1 if shared else c.screening.disagreement_draws,
                    teacher_noise=c.screening.disagreement_noise, teacher_seed=c.seed, **common,
                )  # fmt: skip
                result = d.result
                res["action_disagreement"] = d.action
                res["plan_disagreement"] = d.plan
                # the part of the action number that averaging K teacher draws leaves
                res["action_floor"] = d.action_floor
                res["disagreement_contexts"] = d.num_contexts
            else:
                spec = PairedSpec(self.env_fn, noise_banks=list(c.screening.screening_banks),
                                  progress_bar=False, **common)  # fmt: skip
                result = paired_evaluate(
                    {"student": WAMPolicy(self.student, noise_scale=c.collect.act_noise_scale)},
                    spec,
                )
            succ = result.outcomes("student", "success")
            res["success"] = result.success_rate("student")
            res["screening_successes"] = sum(bool(s) for s in succ)
            res["screening_scenes"] = len(c.screening.screening_seeds)
            res["screening_banks"] = len(c.screening.screening_banks)
            steps = sum(int(m) for m in result.outcomes("student", "macro_steps"))
            self.env_steps += steps * self.student.config.chunk
            prog = [p for p in result.outcomes("student", "progress") if p is not None]
            res["progress"] = float(sum(prog) / len(prog)) if prog else None
        terms = self.calibration_terms(calibration)
        res["calibration_loss"] = None if terms is None else float(sum(terms.values()))
        for k, v in (terms or {}).items():
            res[f"calibration_{k}"] = v
        return res


class CheckpointSelector:
    """The predeclared rule ``config.screening.selection`` over the screened iterations, and the
    copy of the chosen adapters to ``selected/``.

    Args:
        out_dir: the run folder (``selected/`` is written in it).

    Keyword Args:
        config: the run's :class:`~torchrl_wamopd.trainers.OPDConfig` (``selection``,
            ``selection_includes_start``).
        adapters_path: ``iteration -> adapters file`` of a checkpoint (0: the released
            student's), e.g. :meth:`~torchrl_wamopd.trainers.opd_checkpoint.
            OPDCheckpointer.adapters_path`.
    """

    #: The rule of ``selection="disagreement"`` (declared here, not tuned per run).
    rule = SelectionRule()

    def __init__(
        self, out_dir: str | Path, *, config: OPDConfig, adapters_path: Callable[[int], Path]
    ):
        self.out_dir = Path(out_dir)
        self.config = config
        self.adapters_path = adapters_path

    @staticmethod
    def selection_key(entry: dict) -> tuple:
        """``selection="screening"``: higher success, then progress, then lower calibration loss."""

        def val(x, default):
            return default if x is None or (isinstance(x, float) and math.isnan(x)) else x

        return (
            val(entry.get("success"), -1.0),
            val(entry.get("progress"), -math.inf),
            -val(entry.get("calibration_loss"), math.inf),
        )

    def start_is_candidate(self) -> bool:
        """Whether the released student (iteration 0) competes: configured, and saved."""
        return (
            bool(self.config.screening.selection_includes_start) and self.adapters_path(0).is_file()
        )

    def select(self, history: list[dict]) -> dict[str, Any]:
        """Apply the configured rule to the iterations of ``history``.

        The candidates are the trained iterations and, with
        ``config.screening.selection_includes_start`` (and its adapters on disk), the released
        student's screening entry (``iteration = 0``).

        Returns ``{"selected": history entry, "rule": ..., "reason": ...}`` (plus the
        ranking for the disagreement rule).

        Raises:
            ValueError: ``history`` holds no trained iteration.
        """
        if not any(e["iteration"] >= 1 for e in history):
            raise ValueError("no trained iteration to select from yet")
        first = 0 if self.start_is_candidate() else 1
        cands = [e for e in history if e["iteration"] >= first]
        if self.config.screening.selection == "screening":
            best = max(cands, key=self.selection_key)
            return {"selected": best, "rule": "screening: success, progress, calibration loss",
                    "reason": f"iteration {best['iteration']} is first by that order"}  # fmt: skip
        if any(e.get("action_disagreement") is None for e in cands):
            cands = [e for e in cands if e["iteration"] >= 1]
            return {"selected": cands[-1], "rule": "disagreement",
                    "reason": "no screening roll-outs: the last iteration"}  # fmt: skip
        rule = self.rule
        full = all(
            e["screening_scenes"] >= rule.min_scenes and e["screening_banks"] >= rule.min_banks
            for e in cands
        )
        if not full:  # a screening too small to break ties: disagreement alone
            rule = SelectionRule(tolerance=0.0, min_scenes=1, min_banks=1)
        pick = select_checkpoint(
            [
                Candidate(
                    f"iter_{e['iteration']:03d}",
                    e["action_disagreement"],
                    screening_successes=e["screening_successes"],
                    screening_scenes=e["screening_scenes"],
                    screening_banks=e["screening_banks"],
                    plan_disagreement=e.get("plan_disagreement"),
                )
                for e in cands
            ],
            rule=rule,
        )
        best = next(e for e in cands if f"iter_{e['iteration']:03d}" == pick["selected"])
        return {"selected": best, **{k: v for k, v in pick.items() if k != "selected"}}

    def write(self, history: list[dict]) -> None:
        """Copy the selected checkpoint's adapters to ``selected/`` (each file atomically),
        with ``selection.json`` (the choice, the start's entry, ``history`` and ``complete``).

        It is rewritten after every trained iteration, so a run stopped part-way leaves the
        choice among the iterations it finished: ``complete`` is ``True`` only once the last
        of ``config.iterations`` is in ``history``. Nothing is written before the first
        trained iteration.
        """
        if not any(e["iteration"] >= 1 for e in history):
            return
        choice = self.select(history)
        best = choice["selected"]
        sel = self.out_dir / "selected"
        sel.mkdir(exist_ok=True)
        src = self.adapters_path(best["iteration"])
        if not src.is_file():
            warnings.warn(f"cannot select iteration {best['iteration']}: no {src}", stacklevel=2)
            return
        tmp = sel / ".adapters.safetensors.tmp"
        shutil.copyfile(src, tmp)
        os.replace(tmp, sel / "adapters.safetensors")
        before = next((e for e in history if e["iteration"] == 0), None)
        atomic_write_json(
            sel / "selection.json",
            {
                **choice,
                "complete": max(e["iteration"] for e in history) >= self.config.iterations,
                "before": before,
                "history": history,
            },
        )
