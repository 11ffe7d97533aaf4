"""The report of a paired evaluation: ``paired.{json,md,png}`` in an output folder.

``wamopd eval`` writes it after :func:`~torchrl_wamopd.evaluation.paired_evaluate`:

    >>> result = paired_evaluate(policies, spec, out_path=out / "paired.json")  # doctest: +SKIP
    >>> write_report(result, out)  # doctest: +SKIP
"""

from __future__ import annotations

from pathlib import Path

from torchrl_wamopd.evaluation.result import PairedResult
from torchrl_wamopd.utils.io import atomic_write_text

__all__ = ["write_report"]


def write_report(result: PairedResult, out_dir: str | Path) -> dict[str, Path]:
    """Write ``paired.json``, ``paired.md`` and ``paired.png`` into ``out_dir``.

    Examples:
        >>> import tempfile
        >>> r = PairedResult({"policies": ["a", "b"]}, [{"task": "T", "seed": 0, "bank": 0,
        ...     "outcomes": {"a": {"success": False}, "b": {"success": True}}}])
        >>> sorted(write_report(r, tempfile.mkdtemp()))
        ['json', 'markdown', 'plot']
    """
    if not isinstance(result, PairedResult):
        raise TypeError(
            f"write_report takes a PairedResult as result (e.g. PairedResult.from_json(path)), "
            f"got {type(result).__name__}"
        )
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"write_report: out_dir {out} is a file, not a folder")
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / "paired.json", "markdown": out / "paired.md", "plot": out / "paired.png"}
    result.to_json(paths["json"])
    atomic_write_text(paths["markdown"], result.to_markdown())
    result.plot(paths["plot"])
    return paths
