"""The comparison run: its state (:class:`_Comparison`) and :func:`run_comparison`.

``compare.json`` is the run's record: a rerun into the same folder checks that the
config matches (except :data:`_FREE`), skips every finished point and resumes the
training runs of the missing ones (see :mod:`torchrl_wamopd.compare.points`).

Examples:
    >>> from torchrl_wamopd.compare.runner import SCHEMA
    >>> SCHEMA
    'torchrl_wamopd.compare/v1'
"""

from __future__ import annotations

import copy
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from torchrl_wamopd.compare.config import CompareConfig
from torchrl_wamopd.compare.points import POINT_LOOPS, point_key
from torchrl_wamopd.compare.report import write_compare_report
from torchrl_wamopd.compare.summary import summarise
from torchrl_wamopd.utils.io import atomic_write_json, read_json

__all__ = ["SCHEMA", "run_comparison"]

#: The ``schema`` of ``compare.json``.
SCHEMA = "torchrl_wamopd.compare/v1"
#: Config fields that may differ on a rerun of the same output folder (``section.field``).
_FREE = ("methods", "training.num_threads", "eval_workers", "cache_dir")


def _comparable(cfg: dict) -> dict:
    """A config's JSON form without :data:`_FREE`, one entry per top-level field."""
    out = {k: v for k, v in cfg.items() if k not in _FREE}
    for name in _FREE:
        head, _, leaf = name.partition(".")
        if leaf and isinstance(out.get(head), dict):
            out[head] = {k: v for k, v in out[head].items() if k != leaf}
    return out


def _seeds(config: CompareConfig) -> list[int | None]:
    """The seed of each method's runs: ``None`` for the only one (no seed in the keys)."""
    seeds = config.train_seeds
    return [None] if len(seeds) == 1 else list(seeds)


class _Comparison:
    """Holds the run's state: release, JSON record, output folders."""

    def __init__(self, config: CompareConfig, out_dir: str | Path, progress: bool):
        from torchrl_wamopd.releases import Release

        self.given = config
        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.progress = progress
        self.release = Release.load(config.task, path=config.release)
        r = self.release
        self.student, self.teacher, self.codec, self.card = r.student, r.teacher, r.codec, r.card
        self.config = config.resolved(self.card)  # horizon and trajectories from the release
        self.chunk = int(self.student.config.chunk)
        self.json_path = self.out / "compare.json"
        self.record = self._load_record()
        self.record["chunk"] = self.chunk

    def expected_keys(self) -> list[str]:
        """Every point of the configured run, references first."""
        keys = ["released", "teacher"]
        for m in self.config.methods:
            for s in _seeds(self.config):
                keys += [point_key(m, b, s) for b, _ in POINT_LOOPS[m].targets(self, m)]
        return keys

    # --- record
    def _load_record(self) -> dict[str, Any]:
        cfg = self.given.to_dict()
        if self.json_path.is_file():
            rec = read_json(self.json_path, what="comparison record")
            if rec.get("schema") != SCHEMA:
                raise ValueError(f"{self.json_path}: expected schema {SCHEMA!r}")
            old = _comparable(CompareConfig.from_dict(rec.get("config", {})).to_dict())
            new = _comparable(cfg)  # (a record of the flat layout reads as its sections)
            diff = sorted(k for k in new if json.dumps(old.get(k)) != json.dumps(new[k]))
            if diff:
                detail = "; ".join(f"{k}: file {old.get(k)!r}, now {cfg[k]!r}" for k in diff)
                raise ValueError(
                    f"{self.json_path} was made with another config ({detail}); use another "
                    "--out or delete the folder"
                )
            rec["config"] = cfg
            rec["resolved_config"] = self.config.to_dict()
            return rec
        return {
            "schema": SCHEMA,
            "config": cfg,
            "resolved_config": self.config.to_dict(),
            "release": {
                "task": self.config.task,
                "path": self.config.release,
                "screening": self.card.get("screening"),
            },  # fmt: skip
            "points": {},
            "references": {},
        }

    def save(self) -> None:
        """Write the record to ``compare.json`` (atomically)."""
        atomic_write_json(self.json_path, self.record, indent=1, default=str)

    def done(self, key: str) -> bool:
        """Whether the point or reference ``key`` is in the record."""
        return key in self.record["points"] or key in self.record["references"]

    # --- evaluation
    def wam_env_fn(self, max_macro_steps: int | None = None) -> Callable[[], Any]:
        """A maker of the release's WAM env (episodes of ``max_macro_steps``, default: eval's)."""
        c = self.config
        steps = c.max_macro_steps if max_macro_steps is None else int(max_macro_steps)
        return self.release.env_fn(task=c.task, max_macro_steps=steps)

    def state_env_fn(self) -> Callable[[], Any]:
        """A maker of PPO from scratch's state env, with the eval horizon in control steps."""
        from torchrl_wamopd.baselines.ppo import REWARD_MODES
        from torchrl_wamopd.envs import ManiSkillEnv

        c = self.config
        ppo = c.scratch_ppo_config(c.ppo_scratch.frames_per_batch)
        horizon = c.max_macro_steps * self.chunk
        return lambda: ManiSkillEnv(
            c.task,
            obs_mode="state",
            control_mode=ppo.control_mode,
            max_episode_steps=horizon,
            reward_mode=REWARD_MODES[ppo.reward],
        )

    def evaluate(
        self, key: str, policy, *, state_env: bool = False, cached: bool = False
    ) -> dict[str, Any]:
        """Paired evaluation of one point (resumable per unit); a summary with per-unit outcomes.

        ``cached``: a deterministic reference, read from (and added to) ``cache_dir``'s
        :class:`~torchrl_wamopd.evaluation.cache.OutcomeCache` where one is configured.
        """
        from torchrl_wamopd.evaluation import PairedSpec, paired_evaluate
        from torchrl_wamopd.evaluation.cache import OutcomeCache

        c = self.config
        t0 = time.time()
        limit = c.max_macro_steps * (self.chunk if state_env else 1)
        settings = dict(
            seeds=c.eval_seeds,
            noise_banks=list(c.banks),
            max_macro_steps=limit,
            task=c.task,
            progress_bar=self.progress,
        )
        if c.eval_workers > 1:
            settings.update(backend="process", num_workers=c.eval_workers)
        env_fn = self.state_env_fn() if state_env else self.wam_env_fn()
        run_path = self.out / "eval" / f"{key}.json"
        with torch.no_grad():
            if cached and c.cache_dir is not None:
                cache = OutcomeCache.for_codec(c.cache_dir, self.codec)
                spec = PairedSpec(env_fn, cache=cache, **settings)
                result = paired_evaluate({key: policy}, spec, out_path=run_path, cached=[key])
            else:
                spec = PairedSpec(env_fn, **settings)
                result = paired_evaluate({key: policy}, spec, out_path=run_path)
        units = [
            {
                "seed": u["seed"],
                "bank": u["bank"],
                **{
                    f: u["outcomes"][key].get(f)
                    for f in ("success", "progress", "macro_steps", "first_obs_sha256")
                },
            }
            for u in result.units
        ]
        k = sum(bool(u["success"]) for u in units)
        return {
            "env": "state" if state_env else "wam",
            "policy_calls_per_episode": limit,
            "successes": k,
            "n_units": len(units),
            "success_rate": k / len(units),
            "eval_wall_s": round(time.time() - t0, 2),
            "units": units,
        }

    def demo_source(self):
        """The :class:`~torchrl_wamopd.trainers.DemoContextSource` of the release (built once)."""
        if getattr(self, "_demo_source", None) is None:
            from torchrl_wamopd.trainers import DemoContextSource

            self._demo_source = DemoContextSource.from_release(self.release, task=self.config.task)
        return self._demo_source

    def adapted(self, adapters: Path, *, rank: int, alpha: float | None):
        """A copy of the released student with the JointLoRA ``adapters`` file loaded."""
        from torchrl_wamopd.modules import apply_joint_lora, load_lora_adapters

        model = copy.deepcopy(self.student)
        apply_joint_lora(model, rank=rank, alpha=alpha)
        return load_lora_adapters(model, adapters)

    def add_point(self, key: str, method: str, budget: int, train: dict, ev: dict) -> None:
        """Record a point (training record ``train``, evaluation ``ev``) and save."""
        self.record["points"][key] = {"method": method, "budget": int(budget), **train, **ev}
        self.save()


def run_comparison(
    config: CompareConfig,
    *,
    out_dir: str | Path,
    progress: bool = True,
    command: str | None = None,
) -> dict[str, Any]:
    """Run (or resume) the whole comparison and write its report; returns the JSON record.

    Args:
        config: what to run.

    Keyword Args:
        out_dir: the output folder (its contents: :mod:`torchrl_wamopd.compare`).
        progress: tqdm bars (one over all points, and those of each stage).
        command: the command line that made the run, written into the report.

    Returns:
        The content of ``compare.json``: ``config``, ``references`` (teacher,
        released), ``points`` (``"method@budget"`` -> env steps, wall times,
        successes, CIs, McNemar vs released, per-unit outcomes),
        ``steps_to_teacher``, ``ratios``, ``pairing``, ``method_wall_s`` and
        ``invocations`` (command, points run and wall time of every call).

    Examples:
        >>> cfg = CompareConfig(num_seeds=2, banks=(0,), max_macro_steps=2,
        ...                     training={"wam_budgets": (8,)},
        ...                     opd={"contexts": 4, "num_trajectories": 2})
        >>> run_comparison(cfg, out_dir="/tmp/cmp_doc")  # doctest: +SKIP
    """
    from tqdm.auto import tqdm

    from torchrl_wamopd.baselines.ppo_parts import num_threads
    from torchrl_wamopd.modules import WAMPolicy

    t_start = time.time()
    with num_threads(config.training.num_threads):
        cmp = _Comparison(config, out_dir, progress)
        c = cmp.config
        keys = cmp.expected_keys()
        pending = [k for k in keys if not cmp.done(k)]
        bar = tqdm(total=len(keys), desc="compare: points", unit="pt", disable=not progress)
        walls = cmp.record.setdefault("method_wall_s", {})
        try:
            # the references at the card's deployment temperatures
            refs = (("released", cmp.student, "student"), ("teacher", cmp.teacher, "teacher"))
            for name, model, role in refs:
                if not cmp.done(name):
                    policy = WAMPolicy(model, noise_scale=cmp.release.noise_scale(role))
                    ev = cmp.evaluate(name, policy, cached=True)
                    cmp.record["references"][name] = {"method": name, "env_steps": 0, **ev}
                    cmp.save()
                bar.update(1)
            for m in c.methods:
                if all(cmp.done(k) for k in keys if k.startswith(m + "@")):
                    bar.update(sum(k.startswith(m + "@") for k in keys))
                    continue
                t0 = time.time()
                bar.set_description(f"compare: {m}")
                for s in _seeds(c):
                    POINT_LOOPS[m](cmp, m, s).run(bar)
                walls[m] = round(walls.get(m, 0.0) + time.time() - t0, 2)
                cmp.save()
        finally:
            bar.close()
        summarise(cmp)
        cmp.record.setdefault("invocations", []).append(
            {
                "command": command,
                "points_run": len(pending),
                "wall_s": round(time.time() - t_start, 2),
            }
        )
        cmp.save()
        write_compare_report(cmp.record, cmp.out)
    return cmp.record
