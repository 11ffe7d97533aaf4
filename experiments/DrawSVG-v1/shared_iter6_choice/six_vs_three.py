"""Descriptive: each shared_iter6 seed against its own 3-round shared_iter checkpoint.

Paired on the 160 held-out units of round 16's and round 18's reports
(``../../PullCube-v1/opd_default/pair_reports.py``, which first checks that their
teacher and released outcomes agree unit by unit: the same host behaviour).

Usage: .venv/bin/python experiments/DrawSVG-v1/shared_iter6_choice/six_vs_three.py
"""

import sys
from pathlib import Path

ROOT = Path(__file__).parents[3]
sys.path.insert(0, str(ROOT / "experiments" / "PullCube-v1" / "opd_default"))
from pair_reports import pair  # noqa: E402

RESULTS = ROOT / "docs" / "results"


def main(results=RESULTS) -> list[str]:
    """Print (and return) six_vs_three.md's lines from the two committed held-out reports."""
    results = Path(results)
    return pair(results / "drawsvg_shared_iter" / "paired.json", "shared_iter",
                results / "drawsvg_shared_iter6" / "paired.json", "shared_iter6",
                labels=("3 rounds", "6 rounds"))  # fmt: skip


if __name__ == "__main__":
    main()
