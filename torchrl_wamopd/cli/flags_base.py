"""Options every ``wamopd`` command with a config shares (``--config``, ``--out``, ...).

Examples:
    >>> import argparse
    >>> p = argparse.ArgumentParser()
    >>> run_control(p, None, resume="continue")
    >>> p.parse_args(["--out", "x", "--resume"]).resume
    True
"""

from __future__ import annotations

import argparse

__all__ = ["config_option", "flag_names", "is_trajectory_file", "run_control"]


def config_option(parser: argparse.ArgumentParser, cls_name: str) -> None:
    """``--config FILE``: the command's config JSON, under the flags typed."""
    parser.add_argument(
        "--config", default=None, help=f"{cls_name} JSON (flags given on the command line win)"
    )


def run_control(parser: argparse.ArgumentParser, out: str | None, *, resume: str | None) -> None:
    """``--out`` (required when ``out`` is ``None``), ``--resume`` and ``--no-progress``."""
    if out is None:
        parser.add_argument("--out", required=True, help="output folder")
    else:
        parser.add_argument("--out", default=out, help="output folder")
    if resume is not None:
        parser.add_argument("--resume", action="store_true", help=resume)
    parser.add_argument("--no-progress", action="store_true", help="hide progress bars")


def flag_names(flags) -> dict[str, str]:
    """Option dest -> config field, for :func:`~torchrl_wamopd.utils.cliargs.resolve_layers`."""
    return {f.dest: f.field for f in flags}


def is_trajectory_file(path) -> bool:
    """Whether ``--demos PATH`` names a ManiSkill trajectory file (``.h5``), not a folder."""
    return path is not None and str(path).endswith(".h5")
