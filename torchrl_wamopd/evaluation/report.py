"""One call from policies to an output folder: the entry point for ``wamopd eval``."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from torchrl_wamopd.evaluation.paired import PairedResult, paired_evaluate

__all__ = ["evaluate_and_report", "write_report"]


def write_report(result: PairedResult, out_dir: str | Path) -> dict[str, Path]:
    """Write ``paired.json``, ``paired.md`` and ``paired.png`` into ``out_dir``.

    Examples:
        >>> import tempfile
        >>> r = PairedResult({"policies": ["a", "b"]}, [{"task": "T", "seed": 0, "bank": 0,
        ...     "outcomes": {"a": {"success": False}, "b": {"success": True}}}])
        >>> sorted(write_report(r, tempfile.mkdtemp()))
        ['json', 'markdown', 'plot']
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / "paired.json", "markdown": out / "paired.md", "plot": out / "paired.png"}
    result.to_json(paths["json"])
    paths["markdown"].write_text(result.to_markdown())
    result.plot(paths["plot"])
    return paths


def evaluate_and_report(
    policies: Mapping[str, Any],
    env_fn: Callable[[], Any] | Mapping[str, Callable[[], Any]],
    *,
    seeds: Sequence[int],
    noise_banks: Sequence[Any],
    out_dir: str | Path,
    plan_recorder: Any | None = None,
    **kwargs: Any,
) -> PairedResult:
    """Run :func:`paired_evaluate` resumably into ``out_dir`` and write the report.

    ``out_dir/paired.json`` is the resume file (re-running the same command
    after an interruption only evaluates the unfinished units); the markdown
    table, the success plot and, with ``plan_recorder`` (a
    :class:`~torchrl_wamopd.evaluation.PlanStripRecorder`), the plan strips are
    written next to it. Other keyword arguments go to :func:`paired_evaluate`.
    """
    if "out_path" in kwargs:
        raise TypeError("evaluate_and_report writes to out_dir/paired.json; do not pass out_path")
    if plan_recorder is not None:
        if "on_step" in kwargs:
            raise TypeError("pass either plan_recorder or on_step, not both")
        kwargs["on_step"] = plan_recorder
    out = Path(out_dir)
    result = paired_evaluate(
        policies,
        env_fn,
        seeds=seeds,
        noise_banks=noise_banks,
        out_path=out / "paired.json",
        **kwargs,
    )
    write_report(result, out)
    if plan_recorder is not None:
        plan_recorder.save(out / "plan_strips")
    return result
