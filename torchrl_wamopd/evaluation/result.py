"""PairedResult: per-unit outcomes of an exact-paired evaluation, and their statistics.

Every evaluation *unit* is one ``(task, scene seed, noise bank)``. The result is
plain data (JSON round-trip) with the statistics of
:mod:`torchrl_wamopd.evaluation.statistics` and the figures of
:mod:`torchrl_wamopd.evaluation.plots` on top. Units that share a scene seed are
treated as one cluster by the bootstrap, because the noise-bank runs of one scene
are not independent scenes. It is produced by
:func:`~torchrl_wamopd.evaluation.paired_evaluate`.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from torchrl_wamopd.evaluation.plots import plot_success_bars
from torchrl_wamopd.evaluation.statistics import (
    clopper_pearson,
    discordant_counts,
    mcnemar_exact,
    paired_bootstrap_ci,
)
from torchrl_wamopd.utils.io import atomic_write_text

__all__ = ["SCHEMA", "PairedResult"]

SCHEMA = "torchrl_wamopd.paired_evaluation/v1"
_DEFAULT_BOOTSTRAP = {"seed": 0, "num_resamples": 10_000, "cluster": "seed", "confidence": 0.95}


def _rate(values: Sequence[Any]) -> float | None:
    """Mean of the non-``None`` booleans (``None`` when there are none, e.g. old files)."""
    vals = [bool(v) for v in values if v is not None]
    return sum(vals) / len(vals) if vals else None


class PairedResult:
    """Per-unit outcomes of an exact-paired evaluation, with honest statistics.

    Args:
        config: what was evaluated (tasks, policies, seeds, banks, ...; see
            :func:`paired_evaluate`). Must name a ``"reference"`` policy.
        units: one dict per unit: ``{"task", "seed", "bank", "outcomes": {policy:
            {"success", "success_once", "success_at_end", "progress", "macro_steps",
            "return", "wall_s", "first_obs_sha256"}}}``. ``"success"`` is the task's
            latched success (the headline); ``"success_once"`` / ``"success_at_end"``
            are ManiSkill's metrics (success at any step / at the episode's last
            step; files written before they existed lack them).

    Examples:
        >>> units = [
        ...     {"task": "T", "seed": s, "bank": b, "outcomes": {
        ...         "released": {"success": False}, "opd": {"success": s < 2}}}
        ...     for s in range(3) for b in range(2)]
        >>> r = PairedResult({"reference": "released", "policies": ["released", "opd"]}, units)
        >>> r.success_rate("opd", task="T")
        0.6666666666666666
        >>> c = r.compare("opd", task="T")
        >>> c["difference"], c["discordant_better"], c["discordant_worse"], c["mcnemar_p"]
        (0.6666666666666666, 4, 0, 0.125)
        >>> PairedResult.from_json(r.to_json()).compare("opd", task="T") == c
        True
    """

    def __init__(self, config: Mapping[str, Any], units: Sequence[Mapping[str, Any]]):
        if not isinstance(config, Mapping):
            raise TypeError(f"PairedResult config must be a mapping, got {type(config).__name__}")
        if isinstance(units, (str, bytes, Mapping)) or not isinstance(units, Sequence):
            raise TypeError(f"PairedResult units must be a list, got {type(units).__name__}")
        bad = [i for i, u in enumerate(units) if not isinstance(u, Mapping)]
        if bad:
            raise TypeError(f"PairedResult units {bad[:5]} are not mappings")
        names = config.get("policies")
        if names is not None and (
            isinstance(names, (str, bytes))
            or not isinstance(names, Sequence)
            or not all(isinstance(p, str) for p in names)
        ):
            raise TypeError(
                f"PairedResult config 'policies' must be a list of names, got {names!r}"
            )
        config = dict(config)
        units = [dict(u) for u in units]
        for i, u in enumerate(units):
            for key in ("task", "seed", "bank", "outcomes"):
                if key not in u:
                    raise KeyError(f"unit {i} has no {key!r} entry")
        if "policies" not in config:
            seen: list[str] = []
            for u in units:
                seen += [p for p in u["outcomes"] if p not in seen]
            config["policies"] = seen
        if "tasks" not in config:
            config["tasks"] = list(dict.fromkeys(u["task"] for u in units))
        config.setdefault("reference", config["policies"][0] if config["policies"] else None)
        if config["reference"] not in config["policies"]:
            raise KeyError(
                f"reference policy {config['reference']!r} is not among {config['policies']}"
            )
        config["bootstrap"] = {**_DEFAULT_BOOTSTRAP, **dict(config.get("bootstrap", {}))}
        for i, u in enumerate(units):
            missing = [p for p in config["policies"] if p not in u["outcomes"]]
            if missing:
                raise KeyError(f"unit {i} (seed={u['seed']}, bank={u['bank']}) lacks {missing}")
        self.config = config
        self.units = units

    # --- views
    @property
    def policies(self) -> list[str]:
        """Policy names, in evaluation order."""
        return list(self.config["policies"])

    @property
    def reference(self) -> str:
        """The policy others are compared against."""
        return self.config["reference"]

    @property
    def tasks(self) -> list[str]:
        """Tasks, in evaluation order (each is reported separately)."""
        return list(self.config["tasks"])

    def _task_units(self, task: str | None) -> list[dict]:
        if task is None:
            if len(self.tasks) != 1:
                raise ValueError(
                    f"this result holds tasks {self.tasks}; pass task= (tasks are never pooled)"
                )
            task = self.tasks[0]
        units = [u for u in self.units if u["task"] == task]
        if not units:
            raise KeyError(f"no units for task {task!r}; tasks: {self.tasks}")
        return units

    def outcomes(self, policy: str, field: str = "success", *, task: str | None = None) -> list:
        """Per-unit values of one outcome field for one policy, in unit order."""
        if policy not in self.policies:
            raise KeyError(f"unknown policy {policy!r}; policies: {self.policies}")
        return [u["outcomes"][policy].get(field) for u in self._task_units(task)]

    def success_rate(self, policy: str, *, task: str | None = None) -> float:
        """Fraction of the task's units where ``policy`` succeeded."""
        s = self.outcomes(policy, "success", task=task)
        return sum(bool(x) for x in s) / len(s)

    def compare(
        self, policy: str, *, task: str | None = None, reference: str | None = None
    ) -> dict[str, Any]:
        """Paired comparison of ``policy`` against the reference on one task.

        Returns a dict with the unit / scene counts, both success rates, the
        difference (rate units), the per-unit differences, the discordant
        counts, the exact McNemar p-value and the paired bootstrap CI
        (settings from ``config["bootstrap"]``: explicit seed; ``cluster="seed"``
        resamples scene seeds, ``"unit"`` resamples units).
        """
        reference = self.reference if reference is None else reference
        units = self._task_units(task)
        ref = [bool(x) for x in self.outcomes(reference, task=units[0]["task"])]
        oth = [bool(x) for x in self.outcomes(policy, task=units[0]["task"])]
        b, c = discordant_counts(ref, oth)
        boot = self.config["bootstrap"]
        if boot["cluster"] not in ("seed", "unit"):
            raise ValueError(f"bootstrap cluster must be 'seed' or 'unit', got {boot['cluster']!r}")
        clusters = [u["seed"] for u in units] if boot["cluster"] == "seed" else None
        lo, hi = paired_bootstrap_ci(
            ref,
            oth,
            clusters=clusters,
            num_resamples=int(boot["num_resamples"]),
            confidence=float(boot["confidence"]),
            seed=int(boot["seed"]),
        )
        n = len(units)
        return {
            "policy": policy,
            "reference": reference,
            "n_units": n,
            "n_scenes": len({u["seed"] for u in units}),
            "reference_rate": sum(ref) / n,
            "rate": sum(oth) / n,
            "difference": (sum(oth) - sum(ref)) / n,
            "unit_differences": [int(o) - int(r) for r, o in zip(ref, oth)],
            "discordant_better": b,
            "discordant_worse": c,
            "mcnemar_p": mcnemar_exact(ref, oth),
            "ci_low": lo,
            "ci_high": hi,
        }

    def summary(self) -> dict[str, dict[str, Any]]:
        """Per-task statistics: per-policy rates (exact CIs) and paired comparisons."""
        out: dict[str, dict[str, Any]] = {}
        conf = float(self.config["bootstrap"]["confidence"])
        for task in self.tasks:
            units = [u for u in self.units if u["task"] == task]
            if not units:
                continue
            pols = {}
            for p in self.policies:
                succ = [bool(u["outcomes"][p].get("success")) for u in units]
                lo, hi = clopper_pearson(sum(succ), len(succ), confidence=conf)
                prog = [u["outcomes"][p].get("progress") for u in units]
                prog = [x for x in prog if x is not None]
                rets = [u["outcomes"][p].get("return") for u in units]
                rets = [x for x in rets if x is not None]
                steps = [u["outcomes"][p].get("macro_steps") for u in units]
                steps = [x for x in steps if x is not None]
                pols[p] = {
                    "successes": sum(succ),
                    "success_rate": sum(succ) / len(succ),
                    "success_once_rate": _rate(u["outcomes"][p].get("success_once") for u in units),
                    "success_at_end_rate": _rate(
                        u["outcomes"][p].get("success_at_end") for u in units
                    ),
                    "ci_low": lo,
                    "ci_high": hi,
                    "mean_progress": sum(prog) / len(prog) if prog else None,
                    "mean_return": sum(rets) / len(rets) if rets else None,
                    "mean_macro_steps": sum(steps) / len(steps) if steps else None,
                }
            out[task] = {
                "n_units": len(units),
                "n_scenes": len({u["seed"] for u in units}),
                "n_banks": len({str(u["bank"]) for u in units}),
                "reference": self.reference,
                "policies": pols,
                "comparisons": {
                    p: self.compare(p, task=task) for p in self.policies if p != self.reference
                },
            }
        return out

    # --- reports
    def to_markdown(self) -> str:
        """A table shaped like the paper's Table 1 plus the paired tests.

        ``Task | <policy columns> | Improvement | Units``, then one row per
        (task, compared policy) with discordant counts, exact McNemar p and the
        bootstrap CI. Percentage-point changes are computed within task.
        """
        summ = self.summary()
        others = [p for p in self.policies if p != self.reference]
        head = ["Task", *self.policies]
        head += ["Improvement" if len(others) == 1 else f"Improvement ({p})" for p in others] + [
            "Units"
        ]
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for task, s in summ.items():
            best = max(st["success_rate"] for st in s["policies"].values())
            cells = [task]
            for p in self.policies:
                st = s["policies"][p]
                rate = f"{100 * st['success_rate']:.1f}%"
                if st["success_rate"] == best and best > 0 and len(self.policies) > 1:
                    rate = f"**{rate}**"
                cells.append(f"{rate} ({st['successes']}/{s['n_units']})")
            cells += [f"{100 * s['comparisons'][p]['difference']:+.1f} pp" for p in others]
            cells.append(f"{s['n_units']} ({s['n_scenes']} seeds x {s['n_banks']} banks)")
            lines.append("| " + " | ".join(cells) + " |")
        boot = self.config["bootstrap"]
        conf = int(round(100 * float(boot["confidence"])))
        lines += [
            "",
            f"| Task | Comparison | Difference | Discordant (+/-) | Exact McNemar p | {conf}% paired bootstrap CI |",
            "|---|---|---|---|---|---|",
        ]
        for task, s in summ.items():
            for p in others:
                c = s["comparisons"][p]
                lines.append(
                    f"| {task} | {p} vs {self.reference} | {100 * c['difference']:+.1f} pp | "
                    f"{c['discordant_better']}/{c['discordant_worse']} | {c['mcnemar_p']:.4g} | "
                    f"[{100 * c['ci_low']:+.1f}, {100 * c['ci_high']:+.1f}] pp |"
                )
        lines += ["", *self._maniskill_table()]
        lines += [
            "",
            f"Tasks are reported separately. Bootstrap: {boot['num_resamples']} resamples of "
            f"{'scene seeds (the banks of one scene stay together)' if boot['cluster'] == 'seed' else 'units'}"
            f", seed {boot['seed']}. Units sharing a scene seed are not independent scene samples.",
        ]
        randomize = self.config.get("randomize")
        if randomize:
            text = ", ".join(f"{k}={v}" for k, v in randomize.items())
            lines += [
                "",
                f"Randomised scenes ({text}): each scene seed's camera, lighting, robot start "
                "and object draws come from that seed and the randomisation seed alone, the "
                "same for every policy (docs/randomized_eval.md).",
            ]
        return "\n".join(lines) + "\n"

    def _maniskill_table(self) -> list[str]:
        """ManiSkill's ``success_once`` / ``success_at_end`` per task and policy (Markdown)."""
        lines = [
            "| Task | Policy | success_once | success_at_end |",
            "|---|---|---|---|",
        ]
        for task in self.tasks:
            units = [u for u in self.units if u["task"] == task]
            for p in self.policies:
                cells = []
                for field in ("success_once", "success_at_end"):
                    vals = [u["outcomes"][p].get(field) for u in units]
                    vals = [bool(v) for v in vals if v is not None]
                    cells.append(
                        f"{100 * sum(vals) / len(vals):.1f}% ({sum(vals)}/{len(vals)})"
                        if vals
                        else "n/a"
                    )
                lines.append(f"| {task} | {p} | {cells[0]} | {cells[1]} |")
        lines += [
            "",
            "ManiSkill's metrics: success at any step of the episode (`success_once`) and at "
            "its last step (`success_at_end`); the headline success is the latched "
            "`success_once`. n/a: a file written before they were recorded.",
        ]
        return lines

    def to_dict(self, *, summary: bool = True) -> dict[str, Any]:
        """The JSON-ready form: schema tag, config, units and a derived summary.

        ``summary=False`` leaves the summary empty (it is recomputed on load); the
        evaluator writes its per-unit checkpoints that way, since the bootstrap
        costs about 0.1 s per comparison.
        """
        return {
            "schema": SCHEMA,
            "config": self.config,
            "units": self.units,
            "summary": self.summary() if self.units and summary else {},
        }

    def to_json(self, path: str | Path | None = None, *, summary: bool = True) -> str:
        """Serialise to JSON (and write it to ``path`` when given, atomically)."""
        try:
            text = json.dumps(self.to_dict(summary=summary), indent=1, allow_nan=False)
        except ValueError as err:  # NaN / inf: JSON cannot hold them, nothing is written
            where = "" if path is None else f"{path}: "
            raise ValueError(f"{where}the result holds a non-finite (nan / inf) value "
                             f"({err}); nothing written") from err  # fmt: skip
        if path is not None:
            _atomic_write(Path(path), text)
        return text

    @classmethod
    def from_json(cls, source: str | Path) -> PairedResult:
        """Load from a JSON string or a path to a JSON file (the summary is recomputed).

        Raises:
            ValueError: no such file, invalid JSON, not an object, or another schema.
            KeyError, TypeError: a missing or mistyped entry. Every message names the
                file (or says the JSON text was given).
        """
        text = str(source)
        where = "PairedResult JSON text"
        if not text.lstrip().startswith("{"):
            path = Path(source)
            if not path.is_file():
                raise ValueError(f"no such result file: {path}")
            where = f"result file {path}"
            text = path.read_text()
        try:
            data = json.loads(text)
        except json.JSONDecodeError as err:
            raise ValueError(f"{where} is not valid JSON ({err})") from err
        if not isinstance(data, dict):
            raise ValueError(f"{where} must hold a JSON object, got {type(data).__name__}")
        if data.get("schema") != SCHEMA:
            raise ValueError(f"{where}: expected schema {SCHEMA!r}, got {data.get('schema')!r}")
        missing = [k for k in ("config", "units") if k not in data]
        if missing:
            raise KeyError(f"{where} has no {missing} entries")
        try:
            return cls(data["config"], data["units"])
        except (KeyError, TypeError, ValueError) as err:
            msg = err.args[0] if isinstance(err, KeyError) and err.args else str(err)
            raise type(err)(f"{where}: {msg}") from err

    def plot(self, path: str | Path, *, title: str | None = None) -> Path:
        """Save success bars with exact 95% CIs per task and policy (PNG)."""
        return plot_success_bars(self.summary(), path, title=title)

    @classmethod
    def concat(cls, results: Sequence[PairedResult]) -> PairedResult:
        """Join results of different tasks (same policies and reference) into one."""
        if not results:
            raise ValueError("concat needs at least one result")
        first = results[0]
        tasks: list[str] = []
        units: list[dict] = []
        for r in results:
            if r.policies != first.policies or r.reference != first.reference:
                raise ValueError(
                    f"cannot concat results over policies {r.policies} (reference "
                    f"{r.reference!r}) with {first.policies} (reference {first.reference!r})"
                )
            dup = set(tasks) & set(r.tasks)
            if dup:
                raise ValueError(f"task(s) {sorted(dup)} appear in more than one result")
            tasks += r.tasks
            units += r.units
        config = {**first.config, "tasks": tasks}
        return cls(config, units)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(tasks={self.tasks}, policies={self.policies}, "
            f"reference={self.reference!r}, units={len(self.units)})"
        )


def _atomic_write(path: Path, text: str) -> None:
    atomic_write_text(path, text)
