"""Screening, on-policy disagreement and checkpoint selection of :class:`OPDTrainer`.

After every iteration the student is rolled out on the screening split (scene seeds
disjoint from the held-out ones; default 10 scenes x 2 banks). One roll-out serves
both measurements: screening success / progress, and the on-policy disagreement of
the student's executed chunks with the teacher's mean of ``K`` draws on exactly the
contexts the student visited (:func:`~torchrl_wamopd.evaluation.on_policy_disagreement`).
The released student is measured the same way before the first update (history
entry ``iteration = 0``), so every run reports before and after. Its adapters are
kept in ``checkpoints/start/`` and, with ``OPDConfig.selection_includes_start``
(the default), it is a candidate of the rule like every trained iteration: when no
update measures better on the screening roll-outs, the run selects the released
student rather than the least bad change.

The checkpoint is then chosen by the predeclared rule named by ``OPDConfig.selection``:
``"disagreement"`` applies :func:`~torchrl_wamopd.evaluation.select_checkpoint`
(lowest action disagreement; ties within 5 % broken by screening success on at
least 10 scenes x 2 banks); ``"screening"`` is the paper's order (success, progress,
calibration loss).
"""

from __future__ import annotations

import math
import os
import shutil
import time
import warnings
from typing import Any

import torch

from torchrl_wamopd.evaluation.selection import Candidate, SelectionRule, select_checkpoint
from torchrl_wamopd.modules import WAMPolicy, save_lora_adapters
from torchrl_wamopd.utils.io import atomic_write_json

__all__ = ["ScreeningMixin"]


class ScreeningMixin:
    """Screening, disagreement and selection for :class:`OPDTrainer` (needs its attributes)."""

    #: The rule of ``selection="disagreement"`` (declared here, not tuned per run).
    selection_rule = SelectionRule()

    def calibration_terms(self) -> dict[str, float] | None:
        """Each ``loss_*`` term of the OPD loss on the calibration trajectories.

        Logged apart because the sum hides them: on PullCube-v1 the video term was 97 %
        of it and hid a 25 % drop of the action term.
        """
        if self.calibration is None:
            return None
        with torch.no_grad():
            out = self.loss_module(self.calibration.clone())
        return {k: float(v) for k, v in out.items() if k.startswith("loss_")}

    def calibration_loss(self) -> float | None:
        """The OPD loss on the disjoint calibration trajectories (no gradient)."""
        terms = self.calibration_terms()
        return None if terms is None else float(sum(terms.values()))

    def screen(self) -> dict[str, Any]:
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
        if self.screen_enabled and c.screening_seeds:
            common = dict(
                seeds=list(c.screening_seeds),
                max_macro_steps=c.screening_episode_steps,
                task=c.task,
            )
            if c.selection == "disagreement":
                shared = c.disagreement_noise == "shared"
                d = on_policy_disagreement(
                    self.student, self.teacher, self.env_fn, banks=list(c.screening_banks),
                    num_teacher_draws=1 if shared else c.disagreement_draws,
                    teacher_noise=c.disagreement_noise, teacher_seed=c.seed, **common,
                )  # fmt: skip
                result = d.result
                res["action_disagreement"] = d.action
                res["plan_disagreement"] = d.plan
                # the part of the action number that averaging K teacher draws leaves
                res["action_floor"] = d.action_floor
                res["disagreement_contexts"] = d.num_contexts
            else:
                spec = PairedSpec(self.env_fn, noise_banks=list(c.screening_banks),
                                  progress_bar=False, **common)  # fmt: skip
                result = paired_evaluate(
                    {"student": WAMPolicy(self.student, noise_scale=c.act_noise_scale)}, spec
                )
            succ = result.outcomes("student", "success")
            res["success"] = result.success_rate("student")
            res["screening_successes"] = sum(bool(s) for s in succ)
            res["screening_scenes"] = len(c.screening_seeds)
            res["screening_banks"] = len(c.screening_banks)
            steps = sum(int(m) for m in result.outcomes("student", "macro_steps"))
            self.screen_env_steps += steps * self._chunk
            prog = [p for p in result.outcomes("student", "progress") if p is not None]
            res["progress"] = float(sum(prog) / len(prog)) if prog else None
        terms = self.calibration_terms()
        res["calibration_loss"] = None if terms is None else float(sum(terms.values()))
        for k, v in (terms or {}).items():
            res[f"calibration_{k}"] = v
        return res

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

    def _screen_baseline(self) -> None:
        """Measure the student before any update (history entry ``iteration = 0``)."""
        if (
            self.history
            or self.iteration
            or not (self.screen_enabled and self.config.screening_seeds)
        ):
            return
        save_lora_adapters(self.student, self.start_adapters_path)
        screen = self.screen()
        entry = {"iteration": 0, "optim_steps": 0, "env_steps": int(self.env_steps),
                 "screen_env_steps": int(self.screen_env_steps), "wall_s": 0.0, **screen}  # fmt: skip
        self.history.append(entry)
        self._log_scalars({f"before/{k}": v for k, v in screen.items() if v is not None}, step=0)

    def _end_iteration(self) -> None:
        if self.ema is not None:  # the average is the policy: screened, saved, next to act
            self.ema.to_model()
        self.iteration += 1
        screen = self.screen()
        entry = {
            "iteration": self.iteration,
            "optim_steps": int(self.stepper.steps),
            "env_steps": int(self.env_steps),
            "screen_env_steps": int(self.screen_env_steps),
            "wall_s": round(time.time() - self._t0, 2),
            **screen,
        }
        self.history.append(entry)
        self._log_scalars(
            {f"screen/{k}": v for k, v in screen.items() if v is not None}
            | {"env_steps": self.env_steps, "wall_s": entry["wall_s"]}
        )
        self.save_checkpoint()
        self._write_selection()

    @property
    def start_adapters_path(self):
        """The released student's adapters, saved before the first update."""
        return self.checkpoint_dir / "start" / "adapters.safetensors"

    def _adapters_of(self, iteration: int):
        if iteration == 0:
            return self.start_adapters_path
        return self.checkpoint_dir / f"iter_{iteration:03d}" / "adapters.safetensors"

    def select(self) -> dict[str, Any]:
        """Apply the configured rule to the iterations so far.

        The candidates are the trained iterations and, with
        ``config.selection_includes_start`` (and its adapters on disk), the released
        student's screening entry (``iteration = 0``).

        Returns ``{"selected": history entry, "rule": ..., "reason": ...}`` (plus the
        ranking for the disagreement rule).
        """
        if not any(e["iteration"] >= 1 for e in self.history):
            raise ValueError("no trained iteration to select from yet")
        first = 0 if self._start_is_candidate() else 1
        cands = [e for e in self.history if e["iteration"] >= first]
        if self.config.selection == "screening":
            best = max(cands, key=self.selection_key)
            return {"selected": best, "rule": "screening: success, progress, calibration loss",
                    "reason": f"iteration {best['iteration']} is first by that order"}  # fmt: skip
        if any(e.get("action_disagreement") is None for e in cands):
            cands = [e for e in cands if e["iteration"] >= 1]
            return {"selected": cands[-1], "rule": "disagreement",
                    "reason": "no screening roll-outs: the last iteration"}  # fmt: skip
        rule = self.selection_rule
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

    def _start_is_candidate(self) -> bool:
        return bool(self.config.selection_includes_start) and self.start_adapters_path.is_file()

    def _write_selection(self) -> None:
        """Copy the selected checkpoint's adapters to ``selected/`` (each file atomically)."""
        if not any(e["iteration"] >= 1 for e in self.history):
            return
        choice = self.select()
        best = choice["selected"]
        sel = self.out_dir / "selected"
        sel.mkdir(exist_ok=True)
        src = self._adapters_of(best["iteration"])
        if not src.is_file():
            warnings.warn(f"cannot select iteration {best['iteration']}: no {src}", stacklevel=2)
            return
        tmp = sel / ".adapters.safetensors.tmp"
        shutil.copyfile(src, tmp)
        os.replace(tmp, sel / "adapters.safetensors")
        before = next((e for e in self.history if e["iteration"] == 0), None)
        atomic_write_json(
            sel / "selection.json",
            {**choice, "before": before, "history": self.history},
        )
