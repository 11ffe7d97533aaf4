"""Figures a person can look at: video-plan strips and success bars with CIs.

Everything renders off-screen through matplotlib's ``Agg`` backend and writes a
PNG; inputs are plain arrays or tensors so the functions work before (and
without) any model.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["plot_plan_strip", "plot_success_bars", "save_figure"]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | Path) -> Path:
    """Lay out ``fig``, write it to ``path`` (atomically, 120 dpi), close it.

    The format is the suffix's (``.png`` when there is none); a failed write leaves
    any previous ``path`` as it was.
    """
    from torchrl_wamopd.utils.io import atomic_file

    plt = _pyplot()
    fig.tight_layout()
    path = Path(path)
    try:
        with atomic_file(path) as tmp:
            fig.savefig(tmp, dpi=120, format=path.suffix[1:].lower() or "png")
    finally:
        plt.close(fig)
    return path


def _as_uint8_frames(frames: Any, name: str) -> np.ndarray:
    if hasattr(frames, "detach"):  # torch.Tensor
        frames = frames.detach().cpu().numpy()
    arr = np.asarray(frames)
    if arr.ndim != 4 or arr.shape[-1] != 3:
        raise ValueError(f"row {name!r} must be frames of shape [T, H, W, 3], got {arr.shape}")
    if arr.dtype != np.uint8:
        raise TypeError(f"row {name!r} must be uint8 frames, got dtype {arr.dtype}")
    return arr


def plot_plan_strip(
    rows: Mapping[str, Any],
    path: str | Path,
    *,
    title: str | None = None,
    column_labels: Sequence[str] | None = None,
    max_columns: int = 16,
    annotate_divergence: bool = True,
) -> Path:
    """Save a grid of frames: one row per source, one column per macro-step.

    The intended rows are the student's decoded plan, the teacher's decoded
    plan for the same history and the real next frame, so the columns where
    the two plans part ways are visible at a glance. With
    ``annotate_divergence`` each column of the first row is captioned with the
    mean absolute pixel difference between the first two rows (and between
    the first row and the last, when there are three or more rows).

    Args:
        rows: ordered mapping ``name -> uint8 frames [T, H, W, 3]`` (numpy or
            torch); all rows must share ``T``, ``H`` and ``W``.
        path: output PNG path (parent folders are created).
        title: figure title (e.g. task, scene seed, bank).
        column_labels: one label per column; default ``"t=0"``, ``"t=1"``, ...
        max_columns: show at most this many evenly spaced macro-steps.
        annotate_divergence: caption the columns with the plan differences.

    Returns:
        The path written.

    Examples:
        >>> import numpy as np, tempfile, os
        >>> f = np.zeros((3, 8, 8, 3), dtype=np.uint8)
        >>> rows = {"student plan": f, "teacher plan": f + 40, "real next frame": f + 80}
        >>> p = plot_plan_strip(rows, os.path.join(tempfile.mkdtemp(), "strip.png"), title="demo")
        >>> p.name
        'strip.png'
    """
    if not rows:
        raise ValueError("plot_plan_strip needs at least one row")
    arrays = {name: _as_uint8_frames(fr, name) for name, fr in rows.items()}
    shapes = {name: a.shape for name, a in arrays.items()}
    if len(set(shapes.values())) != 1:
        raise ValueError(f"all rows must share [T, H, W, 3], got {shapes}")
    names = list(arrays)
    T = next(iter(shapes.values()))[0]
    if T == 0:
        raise ValueError("rows hold zero frames")
    if column_labels is not None and len(column_labels) != T:
        raise ValueError(f"column_labels has {len(column_labels)} entries for {T} frames")
    cols = np.unique(np.linspace(0, T - 1, num=min(T, max_columns)).round().astype(int))

    def mad(a: str, b: str, t: int) -> float:
        return float(np.abs(arrays[a][t].astype(np.int16) - arrays[b][t].astype(np.int16)).mean())

    plt = _pyplot()
    fig, axes = plt.subplots(
        len(names),
        len(cols),
        figsize=(1.4 * len(cols) + 1.6, 1.5 * len(names) + 0.6),
        squeeze=False,
    )
    for r, name in enumerate(names):
        for c, t in enumerate(cols):
            ax = axes[r][c]
            ax.imshow(arrays[name][t], interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                label = column_labels[t] if column_labels is not None else f"t={t}"
                if annotate_divergence and len(names) >= 2:
                    label += f"\n|{names[0][:1]}-{names[1][:1]}|={mad(names[0], names[1], t):.0f}"
                    if len(names) >= 3:
                        label += (
                            f" |{names[0][:1]}-{names[-1][:1]}|={mad(names[0], names[-1], t):.0f}"
                        )
                ax.set_title(label, fontsize=6)
            if c == 0:
                ax.set_ylabel(name, fontsize=7)
    if title:
        fig.suptitle(title, fontsize=9)
    return save_figure(fig, path)


def plot_success_bars(
    summary: Mapping[str, Mapping[str, Any]],
    path: str | Path,
    *,
    title: str | None = None,
) -> Path:
    """Bars of per-policy success with exact 95% intervals, one group per task.

    Args:
        summary: ``task -> {"policies": {name: {"success_rate", "ci_low",
            "ci_high", ...}}, "n_units": int, ...}`` -- the shape of
            :meth:`PairedResult.summary`.
        path: output PNG path.
        title: figure title.

    Returns:
        The path written.

    Examples:
        >>> import tempfile, os
        >>> s = {"PickCube-v1": {"n_units": 12, "policies": {
        ...     "released": {"success_rate": 0.0, "ci_low": 0.0, "ci_high": 0.26},
        ...     "opd": {"success_rate": 0.58, "ci_low": 0.28, "ci_high": 0.85}}}}
        >>> plot_success_bars(s, os.path.join(tempfile.mkdtemp(), "bars.png")).suffix
        '.png'
    """
    if not summary:
        raise ValueError("plot_success_bars needs at least one task")
    tasks = list(summary)
    policies: list[str] = []
    for t in tasks:
        for p in summary[t]["policies"]:
            if p not in policies:
                policies.append(p)
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(1.2 + 1.6 * len(tasks) * max(1, len(policies)) / 2, 3.2))
    width = 0.8 / max(1, len(policies))
    x = np.arange(len(tasks))
    for j, pol in enumerate(policies):
        rates, lo_err, hi_err = [], [], []
        for t in tasks:
            st = summary[t]["policies"].get(pol)
            if st is None:
                rates.append(np.nan)
                lo_err.append(0.0)
                hi_err.append(0.0)
                continue
            rates.append(100 * st["success_rate"])
            lo_err.append(100 * (st["success_rate"] - st["ci_low"]))
            hi_err.append(100 * (st["ci_high"] - st["success_rate"]))
        pos = x - 0.4 + width * (j + 0.5)
        ax.bar(pos, rates, width, yerr=[lo_err, hi_err], capsize=3, label=pol)
        for xp, rate in zip(pos, rates):
            if not np.isnan(rate):
                ax.text(xp, 1.5, f"{rate:.1f}%", ha="center", va="bottom", fontsize=7)
    ax.set_xticks(x)
    ax.set_xticklabels([f"{t}\n(n={summary[t]['n_units']})" for t in tasks], fontsize=8)
    ax.set_ylabel("success (%) with exact 95% CI")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=7)
    if title:
        ax.set_title(title, fontsize=9)
    return save_figure(fig, path)
