"""The predeclared checkpoint-selection rule on synthetic candidates with known metrics."""

import pytest

from torchrl_wamopd.evaluation import Candidate, SelectionRule, select_checkpoint


def _c(name, d, succ=None, scenes=10, banks=2):
    return Candidate(
        name, d, succ, scenes if succ is not None else 0, banks if succ is not None else 0
    )


def test_lower_disagreement_wins_even_with_worse_screening():
    pick = select_checkpoint([_c("worse", 0.40, 15), _c("better", 0.20, 12)])
    assert pick["selected"] == "better" and pick["decided_by"] == "disagreement"
    assert [r["name"] for r in pick["ranking"]] == ["better", "worse"]
    assert pick["tied"] == ["better"]
    assert "lowest on-policy action disagreement" in pick["rule"]["description"]


def test_ties_go_to_screening_success():
    # 0.204 is within 5 % of 0.200: a tie, broken by 14/20 vs 10/20 screening success
    pick = select_checkpoint([_c("a", 0.200, 10), _c("b", 0.204, 14), _c("c", 0.5, 20)])
    assert pick["selected"] == "b" and pick["decided_by"] == "screening"
    assert pick["tied"] == ["a", "b"]
    assert [r["name"] for r in pick["ranking"]] == ["b", "a", "c"]
    # outside a tighter band the lower disagreement decides
    tight = select_checkpoint([_c("a", 0.200, 10), _c("b", 0.204, 14)],
                              rule=SelectionRule(tolerance=0.01))  # fmt: skip
    assert tight["selected"] == "a"
    absolute = select_checkpoint([_c("a", 0.200, 10), _c("b", 0.204, 14)],
                                 rule=SelectionRule(tolerance=0.01, tolerance_mode="absolute"))  # fmt: skip
    assert absolute["selected"] == "b"
    # equal screening too: lower disagreement, then the earlier candidate
    assert select_checkpoint([_c("x", 0.201, 12), _c("y", 0.200, 12)])["selected"] == "y"
    assert select_checkpoint([_c("x", 0.2, 12), _c("y", 0.2, 12)])["selected"] == "x"


def test_screening_must_cover_the_declared_grid():
    with pytest.raises(ValueError, match=r"'a'.*3 scenes x 2 banks.*>= 10"):
        select_checkpoint([_c("a", 0.2, 3, scenes=3), _c("b", 0.9, 10)])
    with pytest.raises(ValueError, match=r"tie.*\['a', 'b'\] lack"):
        select_checkpoint([_c("a", 0.2), _c("b", 0.2)])
    assert select_checkpoint([_c("a", 0.2), _c("b", 0.9)])["selected"] == "a"
    with pytest.raises(ValueError, match="distinct"):
        select_checkpoint([_c("a", 0.2), _c("a", 0.3)])
    with pytest.raises(ValueError, match="finite"):
        select_checkpoint([_c("a", float("nan"))])
    with pytest.raises(ValueError, match="tolerance_mode"):
        SelectionRule(tolerance_mode="percent")


def test_from_results():
    from torchrl_wamopd.evaluation import OnPolicyDisagreement, PairedResult

    units = [{"task": "T", "seed": s, "bank": b, "outcomes": {"opd": {"success": s % 2 == 0}}}
             for s in range(10) for b in range(2)]  # fmt: skip
    res = PairedResult({"policies": ["opd"]}, units)
    c = Candidate.from_results("opd", OnPolicyDisagreement(0.3, 1.5, 40), res)
    assert (c.screening_successes, c.screening_scenes, c.screening_banks) == (10, 10, 2)
    assert c.action_disagreement == 0.3 and c.plan_disagreement == 1.5
