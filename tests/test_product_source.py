"""The package speaks of the product: no project history in ``torchrl_wamopd/`` source.

A comment or docstring says what the code does and why, in product terms; the history
that led there (numbered rounds of work, project issues, experiment records) belongs
in the records, not in the package. Upstream references such as ``pytorch/rl#2736``
(a bug the code works around) are product facts and are allowed, and so are the
rounds of iterative OPD (``rounds``, ``round_index``, ``round(x)``).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "torchrl_wamopd"

#: What a history reference looks like.
HISTORY = re.compile(
    r"\bround \d+"  # a numbered round of work: "round 24", "round 13's rule"
    r"|\bissues? #?\d+"  # a project issue: "issue 20", "issues #9"
    r"|(?<![\w/.-])#\d{1,4}\b"  # a bare issue number "#20" (not "owner/repo#20", "#1f77b4")
    r"|\bexperiments/|\bdocs/experiments|\bdocs/log/",  # experiment records
    re.IGNORECASE,
)

#: Files allowed to keep history references (none: the package speaks of the product).
PENDING: frozenset[str] = frozenset()


def file_references(path: Path) -> list[str]:
    """``file:line: text`` of every history reference in the source file ``path``."""
    rel = path.relative_to(PACKAGE.parent).as_posix()
    lines = path.read_text(encoding="utf-8").splitlines()
    return [f"{rel}:{n}: {line.strip()}" for n, line in enumerate(lines, 1) if HISTORY.search(line)]


def history_references(*, skip=frozenset()) -> list[str]:
    """Every history reference in the package's ``.py`` files, less the files in ``skip``."""
    paths = sorted(PACKAGE.rglob("*.py"))
    return [
        h
        for p in paths
        if p.relative_to(PACKAGE).as_posix() not in skip
        for h in file_references(p)
    ]


@pytest.mark.parametrize(
    "text",
    [
        "by the rule of round 24: the most successes wins",
        "(``False``: Round 13's rule)",
        "as code (issue 20, item 2)",
        "OPD vs PPO (issues #9 and #12)",
        "see #20",
        "a JSON config under experiments/recipes",
        "notes in docs/experiments.md",
        "the notebook in docs/log/experiments.md",
    ],
)
def test_the_pattern_finds_history(text):
    assert HISTORY.search(text)


@pytest.mark.parametrize(
    "text",
    [
        "x = round(value, 3)",
        "rounds 1..stored.rounds of the stored run",
        "beta_at(schedule, round_index, rounds=rounds)",
        "each round collects fresh contexts",
        "batched torch tensors, pytorch/rl#2736",
        'color="#1f77b4"',
        "experiment_name = 'ppo'  # the logger's experiment folder",
    ],
)
def test_the_pattern_leaves_product_words(text):
    assert not HISTORY.search(text)


def test_package_source_has_no_history_references():
    hits = history_references(skip=PENDING)
    assert not hits, "history references in package source:\n" + "\n".join(hits)


#: The longest a package module may be: past it, a module is split by what its parts do.
MAX_MODULE_LINES = 500


def test_no_package_module_is_longer_than_the_limit():
    long = {str(p.relative_to(PACKAGE)): n for p in sorted(PACKAGE.rglob("*.py"))
            if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES}  # fmt: skip
    assert not long, f"modules over {MAX_MODULE_LINES} lines (split them): {long}"
