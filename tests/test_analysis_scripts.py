"""Every analysis script under experiments/releases_gen2 recomputes its committed record.

Each script runs on a copy of the small records it read (160-unit evaluations, studies,
cards); its output must equal the numbers committed beside them, so a change to the
statistics or to the public API the scripts use fails here.
"""

import importlib.util
import json
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
GEN2 = ROOT / "experiments" / "releases_gen2"
PUSH = GEN2 / "PushCube-v1"


def _script(name):
    spec = importlib.util.spec_from_file_location(f"gen2_{name}", GEN2 / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _eval_dir(tmp_path, src, name):
    d = tmp_path / name
    d.mkdir()
    shutil.copy(src / "paired.json", d / "paired.json")
    return d


def _close(a, b, keys):
    return all(a[k] == pytest.approx(b[k], abs=1e-12) for k in keys)


def _same_reference_rows(result: dict, record: Path):
    """``result`` (a paired.json) has ``record``'s randomisation and released outcomes, unit by unit."""
    old = json.loads((record / "paired.json").read_text())
    assert result["config"]["randomize"] == old["config"]["randomize"]
    for a, b in zip(result["units"], old["units"]):
        assert a["outcomes"]["released"] == b["outcomes"]["released"]


@pytest.mark.parametrize(
    "record",
    [
        PUSH / "opd",
        PUSH.parent / "DrawSVG-v1" / "opd_amend3",
        PUSH.parents[1] / "randomized_eval" / "PushCube-v1",
        PUSH.parents[1] / "randomized_eval" / "DrawSVG-v1",
        PUSH.parent / "PullCube-v1-60k" / "opd",
        PUSH.parents[1] / "randomized_eval" / "PullCube-v1",
    ],
    ids=[
        "PushCube-v1",
        "DrawSVG-v1-amendment3",
        "PushCube-v1-randomised",
        "DrawSVG-v1-randomised",
        "PullCube-v1-amendment6",
        "PullCube-v1-randomised",
    ],  # fmt: skip
)
def test_opd_table_recomputes_the_record(record, tmp_path, capsys):
    out = _script("opd_table").main([str(_eval_dir(tmp_path, record, "opd"))])
    ref = json.loads((record / "opd_table.json").read_text())
    assert out["units"] == ref["units"] == 160
    assert out["success"] == ref["success"]
    assert _close(out["mean_vs_released"], ref["mean_vs_released"],
                  ("difference", "ci_low", "ci_high", "sign_flip_p"))  # fmt: skip
    assert out["target_met"] is ref["target_met"]


@pytest.mark.parametrize(
    "on_record,off_record",
    [(PUSH / "opd", PUSH / "offpolicy"),
     (GEN2 / "DrawSVG-v1" / "opd_amend3", GEN2 / "DrawSVG-v1" / "offpolicy")],
    ids=["PushCube-v1", "DrawSVG-v1-amendment4"],
)  # fmt: skip
def test_offpolicy_table_recomputes_the_record(on_record, off_record, tmp_path, capsys):
    on = _eval_dir(tmp_path, on_record, "on")
    off = _eval_dir(tmp_path, off_record, "off")
    out = _script("offpolicy_table").main([str(on), str(off)])
    ref = json.loads((off_record / "offpolicy_table.json").read_text())
    assert out["off_policy"] == ref["off_policy"]
    assert _close(out["on_minus_off"], ref["on_minus_off"], ("difference", "sign_flip_p"))
    # units that do not pair are refused, not silently matched
    bad = json.loads((off / "paired.json").read_text())
    bad["units"] = bad["units"][:-1]
    (off / "paired.json").write_text(json.dumps(bad))
    with pytest.raises(ValueError, match="different units"):
        _script("offpolicy_table").main([str(on), str(off)])


def test_offpolicy_against_the_action_only_default_recomputes_the_record(tmp_path, capsys):
    on = _eval_dir(tmp_path, PUSH / "controls", "on")  # the action-only default's seeds
    off = _eval_dir(tmp_path, PUSH / "offpolicy", "off")
    dest = tmp_path / "vs_default.json"
    argv = [str(on), str(off), "--on-prefix", "action_only_s", "--out", str(dest)]
    out = _script("offpolicy_table").main(argv)
    ref = json.loads((PUSH / "offpolicy" / "offpolicy_vs_default.json").read_text())
    assert json.loads(dest.read_text()) == ref and list(out["on_policy"]) == [
        f"action_only_s{s}" for s in range(3)
    ]
    assert not (off / "offpolicy_table.json").exists()  # --out, not the folder's table
    with pytest.raises(ValueError, match="no nothing_s"):
        _script("offpolicy_table").main([str(on), str(off), "--on-prefix", "nothing_s"])


def test_offpolicy_control_of_the_fixed_package_default_recomputes_the_record(tmp_path, capsys):
    """Amendment 10: the default (the action-only fixed package) against its off-policy arm."""
    rec = PUSH / "controls" / "offp_fixed"
    on = _eval_dir(tmp_path, PUSH / "controls" / "fixed_ao", "on")
    off = _eval_dir(tmp_path, rec, "off")
    dest = tmp_path / "table.json"
    argv = [str(on), str(off), "--on-prefix", "fixed_package_ao_s",
            "--off-prefix", "off_policy_fixed_s", "--out", str(dest)]  # fmt: skip
    out = _script("offpolicy_table").main(argv)
    assert json.loads(dest.read_text()) == json.loads((rec / "offpolicy_table.json").read_text())
    assert list(out["off_policy"]) == [f"off_policy_fixed_s{s}" for s in range(3)]
    assert out["on_policy_beats_off_policy"] is False
    with pytest.raises(ValueError, match="no fixed_package_ao_s\\* or off_s\\* policies"):
        _script("offpolicy_table").main([str(on), str(off), "--on-prefix", "fixed_package_ao_s"])


def test_controls_table_renames_a_row_and_reads_it_against_the_default(tmp_path, capsys):
    mod = _script("controls_table")
    ctrl = _eval_dir(tmp_path, PUSH / "controls", "ctrl")  # the action-only default's seeds
    joint = _eval_dir(tmp_path, PUSH / "opd", "joint")  # joint OPD, evaluated as opd_s<seed>
    out = mod.main([str(ctrl), str(joint), "--rename", "opd=joint"])
    assert list(out["rows"]) == ["action_only", "joint", "fixed_package", "off_policy_demos"]
    assert "default_choice" not in out  # default_choice.py makes amendment 7's choice
    ref = json.loads((PUSH / "controls" / "controls_table.json").read_text())["rows"]
    # joint against action-only is the stored action-only-against-joint, sign flipped
    got = out["rows"]["joint"]["mean_vs_action_only"]["difference"]
    assert got == pytest.approx(-ref["action_only"]["mean_vs_default_opd"]["difference"], abs=1e-12)
    assert out["rows"]["joint"]["seeds"] == {
        f"joint_s{k}": v for k, v in ((n[5:], r) for n, r in ref["opd"]["seeds"].items())
    }
    with pytest.raises(ValueError, match="no nothing_s<seed> policies"):
        mod.main([str(ctrl), "--rename", "nothing=joint"])
    with pytest.raises(ValueError, match="action_only_s<seed> policies exist already"):
        mod.main([str(ctrl), str(joint), "--rename", "opd=action_only"])


def test_choose_budget_recomputes_the_record(tmp_path, capsys):
    def folders(*tasks):
        for task in tasks:
            work = tmp_path / task / "work"
            work.mkdir(parents=True, exist_ok=True)
            shutil.copy(GEN2 / task / "study.json", work / "study.json")
        return [str(tmp_path / t) for t in tasks]

    out = _script("choose_budget").main(
        [*folders("PushCube-v1", "DrawSVG-v1"), "--out", str(tmp_path / "budget.json")]
    )
    assert out == json.loads((GEN2 / "budget.json").read_text())
    assert out["student_budget"] == 200 and out["tasks"] == ["DrawSVG-v1", "PushCube-v1"]
    # a task whose teacher failed the gate takes no part
    more = _script("choose_budget").main(
        [*folders("PushCube-v1", "DrawSVG-v1", "PullCube-v1"), "--out", str(tmp_path / "b2.json")]
    )
    assert more["gate_failed"] == ["PullCube-v1"] and more["gaps_pp"] == out["gaps_pp"]


def test_card_heldout_recomputes_the_card(tmp_path, capsys):
    release = tmp_path / "release"
    release.mkdir()
    card = json.loads((PUSH / "card.json").read_text())
    committed = card.pop("heldout")
    (release / "card.json").write_text(json.dumps(card))
    held = _script("card_heldout").main(
        [str(release), str(PUSH / "heldout"), str(PUSH / "heldout" / "plan_diagnostics.json")]
    )
    assert _close(held, committed, ("difference", "mcnemar_p", "ci_low", "ci_high"))
    assert held["successes"] == committed["successes"] == {"teacher": 137, "student": 102}
    assert json.loads((release / "card.json").read_text())["heldout"]["units"] == 160
    assert "held-out" in (release / "card.md").read_text().lower()


def test_controls_table_rows_and_the_default_choice(tmp_path, capsys):
    mod = _script("controls_table")
    # two evaluations of the same units: default OPD's, and the off-policy seeds renamed
    # to stand in for a control row (the statistics read only names and outcomes)
    on = _eval_dir(tmp_path, PUSH / "opd", "on")
    off = json.loads((PUSH / "offpolicy" / "paired.json").read_text())
    for u in off["units"]:
        u["outcomes"] = {(f"action_only_s{k[5:]}" if k.startswith("off_s") else k): v
                         for k, v in u["outcomes"].items()}  # fmt: skip
    off["config"]["policies"] = [
        f"action_only_s{p[5:]}" if p.startswith("off_s") else p for p in off["config"]["policies"]
    ]
    ev = tmp_path / "ctrl_eval"
    ev.mkdir()
    (ev / "paired.json").write_text(json.dumps(off))
    runs = {"opd": tmp_path / "opd", "action_only": tmp_path / "ctrl" / "action_only"}
    for row, root in runs.items():
        src = "opd" if row == "opd" else "offpolicy"
        for s in range(3):
            (root / f"seed{s}" / "selected").mkdir(parents=True)
            shutil.copy(PUSH / src / f"selection_seed{s}.json",
                        root / f"seed{s}" / "selected" / "selection.json")  # fmt: skip
    argv = ["--default-runs", str(runs["opd"]), "--control-runs", str(tmp_path / "ctrl")]
    out = mod.main([str(ev), str(on), *argv])
    assert set(out["rows"]) == {"opd", "action_only"}
    assert (ev / "controls_table.json").is_file()
    ref = json.loads((PUSH / "offpolicy" / "offpolicy_table.json").read_text())["on_minus_off"]
    # the stand-in row is the off-policy record: its mean vs default OPD is off - on
    got = out["rows"]["action_only"]["mean_vs_default_opd"]
    assert got["difference"] == pytest.approx(-ref["difference"], abs=1e-12)
    choice = out["default_choice"]
    assert choice["totals"]["fixed_package"] is None  # no runs: not a candidate
    totals = {k: v for k, v in choice["totals"].items() if v is not None}
    assert choice["chosen"] == mod.choose_default(choice["totals"])
    assert totals[choice["chosen"]] == max(totals.values())
    # evaluations whose units do not pair are refused, not merged
    off["units"][0]["outcomes"]["released"]["first_obs_sha256"] = "0" * 64
    (ev / "paired.json").write_text(json.dumps(off))
    with pytest.raises(ValueError, match="first observations differ"):
        mod.main([str(ev), str(on), *argv])


def test_default_choice_reads_every_pairs_screening_records():
    mod = _script("default_choice")
    tie = {"action_only": 69, "joint": 69, "fixed_package": 60}
    assert mod.choose(tie) == "action_only"  # ties go to the current default
    assert mod.choose({**tie, "joint": 70}) == "joint"
    assert mod.choose({**tie, "joint": None}) is None
    out = mod.default_choice()
    # PushCube-v1's counts are amendment 2's, stored independently in its controls table
    ref = json.loads((PUSH / "controls" / "controls_table.json").read_text())["default_choice"]
    names = {"action_only": "action_only", "joint": "opd"}  # amendment 7b reruns the fixed package
    for cand, old in names.items():
        push = out["per_candidate"][cand]["PushCube-v1"]
        assert [r["screening_successes"] for r in push] == ref["screening_successes"][old]
        assert {r["units"] for r in push} == {20}
    # DrawSVG-v1's action-only seeds are amendment 3's selected rounds (seed 0 re-selected)
    draw = out["per_candidate"]["action_only"]["DrawSVG-v1"]
    assert [r["iteration"] for r in draw] == [4, 5, 6]
    stored = GEN2 / "default_choice.json"
    if stored.is_file():  # the record, once every candidate ran, recomputes exactly
        assert json.loads(stored.read_text()) == json.loads(json.dumps(out))
        assert out["chosen"] in mod.CANDIDATES
    else:
        assert out["chosen"] is None


def test_drawsvg_joint_rows_recompute_the_record(tmp_path, capsys):
    """Amendment 7's held-out rows: joint OPD against the action-only default on DrawSVG-v1."""
    draw = GEN2 / "DrawSVG-v1"
    joint = _eval_dir(tmp_path, draw / "controls", "joint")
    default = _eval_dir(tmp_path, draw / "opd_amend3", "default")
    out = _script("controls_table").main([str(joint), str(default), "--rename", "opd=action_only"])
    ref = json.loads((draw / "controls" / "controls_table.json").read_text())
    assert out["units"] == ref["units"] == 160
    for row in ("action_only", "joint"):
        assert out["rows"][row]["seeds"] == ref["rows"][row]["seeds"]
    keys = ("difference", "ci_low", "ci_high", "sign_flip_p")
    assert _close(
        out["rows"]["joint"]["mean_vs_action_only"],
        ref["rows"]["joint"]["mean_vs_action_only"],
        keys,
    )


@pytest.mark.parametrize(
    "task,folder,default",
    [("PushCube-v1", "fixed_ao", "controls"), ("DrawSVG-v1", "fixed", "opd_amend3"),
     ("PullCube-v1-60k", "fixed_ao", "opd")],
)  # fmt: skip
def test_fixed_package_rows_recompute_the_record(task, folder, default, tmp_path, capsys):
    """The rule's pick (amendment 7, the default since amendment 9) against the action-only
    iterative recipe, held-out, on every packaged task."""
    rec = GEN2 / task / "controls" / folder
    args = [
        str(_eval_dir(tmp_path, rec, "fixed")),
        str(_eval_dir(tmp_path, GEN2 / task / default, "dflt")),
    ]
    if default != "controls":  # the iterative default's seeds, evaluated as opd_s<seed>
        args += ["--rename", "opd=action_only"]
    out = _script("controls_table").main(args)
    ref = json.loads((rec / "controls_table.json").read_text())
    row = "fixed_package" if task == "DrawSVG-v1" else "fixed_package_ao"
    assert out["rows"][row]["seeds"] == ref["rows"][row]["seeds"]
    keys = ("difference", "ci_low", "ci_high", "sign_flip_p")
    assert _close(
        out["rows"][row]["mean_vs_action_only"], ref["rows"][row]["mean_vs_action_only"], keys
    )


def test_ppo_scratch_table_applies_amendment_8s_rule():
    """E_PPO is the first budget whose seed mean reaches 77.5 %; no ratio before every point."""
    mod = _script("ppo_scratch_table")

    def recs(successes):  # successes[budget index][seed]
        return {s: {"points": {f"ppo_scratch@{b}": {"successes": successes[i][s], "n_units": 160}
                               for i, b in enumerate(mod.BUDGETS)}} for s in mod.SEEDS}  # fmt: skip

    below = [[100, 110, 120]] * 5  # mean 68.75 % everywhere
    out = mod.table(recs(below), reference_160k=[100, 110, 120])
    assert out["e_ppo"] is None and out["target_met"] and out["host_check"]["same_host"]
    assert out["ratio_below"]["iterative"] == pytest.approx(20_461 / 1_024_000)
    reach = [[100, 110, 120], [124, 124, 124], [130, 120, 125], [0, 0, 0], [0, 0, 0]]
    out = mod.table(recs(reach), reference_160k=[90, 40, 92])
    assert out["e_ppo"] == 256_000 and not out["target_met"]  # 124 / 160 = 77.5 %
    assert out["ratio"]["default"] == pytest.approx(27_624 / 256_000)
    assert out["host_check"]["same_host"] is False
    partial = recs(below)
    del partial[2]["points"]["ppo_scratch@1024000"]
    with pytest.raises(ValueError, match=r"no ratio before every point exists; missing \['seed 2"):
        mod.table(partial)
    assert mod.first_generation_160k() == [90, 40, 92]  # the committed first-generation points


def test_ppo_scratch_table_applies_amendment_18s_budget_and_record_check(tmp_path, capsys):
    """Amendment 18: the sixth budget B50' = 1 382 000 decides, and the new run's points are compared
    unit for unit with amendment 8's committed ones (equal on every shared point: it extends them)."""
    mod = _script("ppo_scratch_table")
    rec = PUSH / "ppo_scratch"
    budgets = (*mod.BUDGETS, 1_382_000)
    committed = {s: json.loads((rec / f"points_seed{s}.json").read_text()) for s in mod.SEEDS}
    runs = tmp_path / "runs"
    for s, pts in committed.items():  # the committed points plus a 1 382 000 point below the level
        top = {**pts["ppo_scratch@1024000"], "budget": 1_382_000, "env_steps": 1_382_000}
        (runs / f"seed{s}").mkdir(parents=True)
        points = {**pts, "ppo_scratch@1382000": {**top, "successes": 100}}
        (runs / f"seed{s}" / "compare.json").write_text(json.dumps({"points": points}))
    args = [str(runs), "--budgets", *map(str, budgets), "--b50", "1382000", "--record", str(rec)]
    out = mod.main(args)
    assert out["e_ppo"] is None and out["target_met"] and out["b50"] == 1_382_000
    assert out["ratio_below"]["default"] == pytest.approx(27_624 / 1_382_000)  # below 1/50
    assert out["record_check"]["extends_record"]
    assert out["record_check"]["seeds"]["0"]["shared"][-1] == "ppo_scratch@1024000"
    data = json.loads((runs / "seed1" / "compare.json").read_text())
    data["points"]["ppo_scratch@400000"]["units"][3] = "changed"
    (runs / "seed1" / "compare.json").write_text(json.dumps(data))
    out = mod.main(args)
    assert not out["record_check"]["extends_record"]
    assert "ppo_scratch@400000" not in out["record_check"]["seeds"]["1"]["equal"]
    with pytest.raises(ValueError, match=r"missing \['seed 0 @ 1382000"):
        mod.main([str(rec), "--budgets", *map(str, budgets), "--b50", "1382000"])


def test_ppo_scratch_table_recomputes_the_record(tmp_path, capsys):
    """Amendment 8's outcome, from the committed points of the three seeds."""
    rec = PUSH / "ppo_scratch"
    out = _script("ppo_scratch_table").main([str(rec)])
    ref = json.loads((rec / "ppo_scratch_table.json").read_text())
    assert out == ref
    assert [r["budget"] for r in out["rows"]] == [160_000, 256_000, 400_000, 640_000, 1_024_000]


def test_ppo_scratch_table_recomputes_amendment_18s_record(capsys):
    """Amendment 18's outcome, from its committed points: the seed mean stays below 77.5 % at
    every budget to B50' (one seed alone above it at 1 382 000), and its points at 160 000 -
    1 024 000 equal amendment 8's unit for unit."""
    rec = PUSH / "ppo_scratch50"
    budgets = ["160000", "256000", "400000", "640000", "1024000", "1382000"]
    args = [
        str(rec),
        "--budgets",
        *budgets,
        "--b50",
        "1382000",
        "--record",
        str(PUSH / "ppo_scratch"),
    ]
    out = _script("ppo_scratch_table").main(args)
    assert out == json.loads((rec / "ppo_scratch_table.json").read_text())
    assert out["target_met"] and out["e_ppo"] is None and out["record_check"]["extends_record"]
    assert out["rows"][-1]["successes"] == [76, 72, 140] and out["rows"][-1]["mean"] == 0.6
    assert out["ratio_below"]["default"] < 1 / 50


def test_host_check_finds_each_kind_of_difference(tmp_path, capsys):
    """Amendment 10b's host check: same weights, same outcomes, same scenes, or where not."""
    rec = GEN2 / "DrawSVG-v1" / "controls" / "fixed"
    new = _eval_dir(tmp_path, rec, "new")
    mod = _script("host_check")
    same = mod.main([str(new), str(rec)])
    assert same["units"] == 160 and same["first_obs_differ"] == []
    assert all(
        r["same_weights"] and r["same_outcome_units"] == 160 for r in same["policies"].values()
    )
    data = json.loads((new / "paired.json").read_text())
    data["config"]["policy_fingerprints"]["fixed_package_s1"] = "0" * 64
    unit = data["units"][5]
    unit["outcomes"]["teacher"]["success"] = not unit["outcomes"]["teacher"]["success"]
    data["units"][7]["outcomes"]["released"]["first_obs_sha256"] = "f" * 64
    (new / "paired.json").write_text(json.dumps(data))
    dest = tmp_path / "check.json"
    out = mod.main([str(new), str(rec), "--out", str(dest)])
    assert json.loads(dest.read_text()) == out
    key = [data["units"][7]["seed"], data["units"][7]["bank"]]
    assert out["first_obs_differ"] == [key]
    assert not out["policies"]["fixed_package_s1"]["same_weights"]
    assert out["policies"]["fixed_package_s0"]["same_weights"]
    teacher = out["policies"]["teacher"]
    assert teacher["same_outcome_units"] == 159
    assert teacher["units_differing"] == [[unit["seed"], unit["bank"]]]
    data["units"] = data["units"][:-1]
    (new / "paired.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match="different units"):
        mod.main([str(new), str(rec)])


def test_selection_order_picks_the_papers_epoch_from_a_runs_own_history(tmp_path, capsys):
    """Amendment 11: the screening order applied to the screening history a run kept."""
    sel = [
        GEN2 / "DrawSVG-v1" / "controls" / f"selection_fixed_package_seed{s}.json" for s in range(3)
    ]
    runs = _fake_runs(tmp_path, sel)
    mod = _script("selection_order")
    dest = tmp_path / "picks.json"
    out = mod.main([str(r) for r in runs] + ["--out", str(dest)])
    assert json.loads(dest.read_text()) == out
    got = {
        n: (e["disagreement_epoch"], e["screening_epoch"], e["screening_successes"])
        for n, e in out.items()
    }
    assert got == {
        "screening_sel_s0": (3, 4, 11),
        "screening_sel_s1": (1, 1, 9),
        "screening_sel_s2": (3, 1, 10),
    }
    assert (
        capsys.readouterr().out.splitlines()[0]
        == f"screening_sel_s0={out['screening_sel_s0']['adapters']}"
    )
    (runs[0] / "checkpoints" / "iter_004" / "adapters.safetensors").unlink()
    with pytest.raises(FileNotFoundError, match="no adapters for epoch 4"):
        mod.main([str(runs[0])])
    with pytest.raises(ValueError, match="named seed<s>"):
        mod.main([str(tmp_path)])


def test_seed_cache_serves_a_records_reference_rows_to_a_new_evaluation(tmp_path, capsys):
    """Amendment 10c: the record's teacher and released outcomes, keyed as `wamopd eval` reads them."""
    from torchrl_wamopd.evaluation.cache import OutcomeCache
    from torchrl_wamopd.evaluation.result import PairedResult
    from torchrl_wamopd.releases import Release

    rec = PUSH / "controls" / "fixed_ao"
    out = _script("seed_cache").main(
        [str(rec), "--release", "PushCube-v1", "--cache", str(tmp_path / "cache")]
    )
    assert out["outcomes_stored"] == 320
    record = PairedResult.from_json((rec / "paired.json").read_text())
    cache = OutcomeCache.for_codec(tmp_path / "cache", Release.load("PushCube-v1").codec)
    unit = record.units[3]
    key = cache.unit_key(
        unit["seed"], unit["bank"], {"max_macro_steps": record.config["max_macro_steps"]}
    )
    fp = record.config["policy_fingerprints"]["teacher"]
    assert cache.get("PushCube-v1", fp, key) == unit["outcomes"]["teacher"]
    with pytest.raises(KeyError, match="no fingerprint"):
        _script("seed_cache").main(
            [
                str(rec),
                "--release",
                "PushCube-v1",
                "--cache",
                str(tmp_path / "c2"),
                "--policies",
                "nobody",
            ]
        )


def test_merge_evals_joins_a_records_rows_and_copies_a_row(tmp_path, capsys):
    """Amendment 10d: this host's rows first, a record's missing rows after, a copied row."""
    a = _eval_dir(tmp_path, GEN2 / "DrawSVG-v1" / "controls" / "fixed", "a")
    b = _eval_dir(tmp_path, GEN2 / "DrawSVG-v1" / "offpolicy", "b")
    mod = _script("merge_evals")
    out = tmp_path / "merged"
    res = mod.main([str(out), str(a), str(b), "--copy", "sel_s1=fixed_package_s1"])
    rb = json.loads((b / "paired.json").read_text())
    extra = [n for n in rb["config"]["policies"] if n not in ("teacher", "released")]
    assert res.policies[:5] == ["teacher", "released"] + [f"fixed_package_s{s}" for s in range(3)]
    assert res.policies[5:] == extra + ["sel_s1"]
    assert res.outcomes("sel_s1") == res.outcomes("fixed_package_s1")
    assert res.outcomes(extra[0]) == [u["outcomes"][extra[0]]["success"] for u in rb["units"]]
    again = json.loads((out / "paired.json").read_text())
    assert again["config"]["copies"] == {"sel_s1": "fixed_package_s1"}
    assert (out / "paired.md").read_text().startswith("|")
    with pytest.raises(ValueError, match="no row 'nobody'"):
        mod.main([str(out), str(a), "--copy", "x=nobody"])
    bad = json.loads((b / "paired.json").read_text())
    bad["units"][0]["outcomes"]["released"]["first_obs_sha256"] = "0" * 64
    (b / "paired.json").write_text(json.dumps(bad))
    with pytest.raises(ValueError, match="first observations differ"):
        mod.main([str(out), str(a), str(b)])


def _fake_runs(tmp_path, selections):
    """Run folders ``seed<s>`` holding a record's selection.json and an adapters file per epoch."""
    runs = []
    for s, src in enumerate(selections):
        run = tmp_path / f"seed{s}"
        (run / "selected").mkdir(parents=True)
        shutil.copy(src, run / "selected" / "selection.json")
        for k in range(1, 11):
            (run / "checkpoints" / f"iter_{k:03d}").mkdir(parents=True)
            (run / "checkpoints" / f"iter_{k:03d}" / "adapters.safetensors").write_bytes(b"x")
        runs.append(run)
    return runs


def test_amendment_11_pushcube_records_recompute(tmp_path, capsys):
    """Amendment 11 on PushCube-v1: the epochs, the host check and D recompute from the records."""
    rec = PUSH / "controls" / "selection"
    sel = [PUSH / "controls" / f"selection_fixed_package_ao_seed{s}.json" for s in range(3)]
    picks = _script("selection_order").main([str(r) for r in _fake_runs(tmp_path, sel)])
    stored = json.loads((rec / "screening_picks.json").read_text())
    for name in stored:
        got = {
            k: picks[name][k]
            for k in ("disagreement_epoch", "screening_epoch", "screening_successes")
        }
        assert got == {k: stored[name][k] for k in got}
    check = _script("host_check").main([str(rec), str(PUSH / "controls" / "fixed_ao")])
    assert check == json.loads((rec / "host_check.json").read_text())
    assert all(
        r["same_weights"] and r["same_outcome_units"] == 160 for r in check["policies"].values()
    )
    argv = [
        str(rec),
        str(rec),
        "--on-prefix",
        "screening_sel_s",
        "--off-prefix",
        "fixed_package_ao_s",
    ]
    out = _script("offpolicy_table").main(argv + ["--out", str(tmp_path / "t.json")])
    assert out == json.loads((rec / "selection_table.json").read_text())
    assert out["on_minus_off"]["difference"] < 0  # so the default's selection does not move


def test_amendment_10b_drawsvg_records_recompute(tmp_path, capsys):
    """DrawSVG-v1's off-policy arm of the default and amendment 11's DrawSVG-v1 rows, from the records."""
    rec = GEN2 / "DrawSVG-v1" / "controls" / "offp_fixed"
    fixed = GEN2 / "DrawSVG-v1" / "controls" / "fixed"
    merged = tmp_path / "merged"
    _script("merge_evals").main(
        [str(merged), str(rec), str(fixed), "--copy", "screening_sel_s1=fixed_package_s1"]
    )
    got, ref = (json.loads((d / "paired.json").read_text()) for d in (merged, rec / "merged"))
    assert got["config"].pop("merged_from") == [str(rec), str(fixed)]
    assert ref["config"].pop("merged_from") == [
        "experiments/releases_gen2/DrawSVG-v1/controls/offp_fixed",
        "experiments/releases_gen2/DrawSVG-v1/controls/fixed",
    ]
    assert got == ref
    check = _script("host_check").main([str(rec), str(fixed)])
    assert check == json.loads((rec / "host_check.json").read_text())
    table = _script("offpolicy_table")
    on_off = table.main([str(merged), str(merged), "--on-prefix", "fixed_package_s",
                         "--off-prefix", "off_policy_fixed_s", "--out", str(tmp_path / "a.json")])  # fmt: skip
    assert on_off == json.loads((rec / "offpolicy_table.json").read_text())
    assert on_off["on_policy_beats_off_policy"] is True
    sel = table.main([str(merged), str(merged), "--on-prefix", "screening_sel_s",
                      "--off-prefix", "fixed_package_s", "--out", str(tmp_path / "b.json")])  # fmt: skip
    assert sel == json.loads((rec / "selection_table.json").read_text())


@pytest.mark.parametrize("task", ["PushCube-v1", "PullCube-v1"])
def test_amendments_12_and_16_randomised_default_recomputes(task, tmp_path, capsys):
    """The default's seeds under randomised scenes (PushCube-v1: amendment 12; PullCube-v1: amendment 16);
    teacher and released are the randomised record's."""
    rec = PUSH.parents[1] / "randomized_eval" / f"{task}-default"
    d = _eval_dir(tmp_path, rec, "rand")
    out = _script("opd_table").main([str(d), "--prefix", "fixed_package_ao_s"])
    ref = json.loads((rec / "opd_table.json").read_text())
    assert out["success"] == ref["success"]
    assert _close(out["mean_vs_released"], ref["mean_vs_released"],
                  ("difference", "ci_low", "ci_high", "sign_flip_p"))  # fmt: skip
    assert out["mean_vs_released"]["difference"] > 0  # the gain keeps its sign
    new = json.loads((rec / "paired.json").read_text())
    _same_reference_rows(new, PUSH.parents[1] / "randomized_eval" / task)
    pair = {"PushCube-v1": "PushCube-v1", "PullCube-v1": "PullCube-v1-60k"}[task]
    held_out = json.loads((GEN2 / pair / "controls" / "fixed_ao" / "paired.json").read_text())
    # the held-out record's weights and temperatures
    assert new["config"]["policy_fingerprints"] == held_out["config"]["policy_fingerprints"]


def _recompute_package_rows(tmp_path, rec, sources, cand, default, table_name):
    """Merge ``sources`` (folders relative to ``rec``, the first wins) as the record did and recompute
    its candidate − default table and its per-seed table: both must equal the committed files. Returns
    the table and both results' ``merged_from`` lists (this run's, the record's)."""
    merged = tmp_path / "merged"
    _script("merge_evals").main([str(merged)] + [str((rec / s).resolve()) for s in sources])
    got, ref = (json.loads((d / "paired.json").read_text()) for d in (merged, rec / "merged"))
    got_from, ref_from = got["config"].pop("merged_from"), ref["config"].pop("merged_from")
    assert got == ref
    table = _script("offpolicy_table").main(
        [str(merged), str(merged), "--on-prefix", cand, "--off-prefix", default,
         "--out", str(tmp_path / "t.json")]
    )  # fmt: skip
    assert table == json.loads((rec / table_name).read_text())
    out = _script("opd_table").main([str(merged), "--prefix", cand])
    assert out == json.loads((rec / "opd_table.json").read_text())
    return table, got_from, ref_from


def test_amendment_13_whole_episode_rows_recompute(tmp_path, capsys):
    """The default's package in whole 62-step episodes on DrawSVG-v1, against the default, from the records."""
    rec = GEN2 / "DrawSVG-v1" / "controls" / "whole"
    fixed = GEN2 / "DrawSVG-v1" / "controls" / "fixed"
    table, got_from, ref_from = _recompute_package_rows(
        tmp_path,
        rec,
        [".", "../fixed"],
        "fixed_package_whole_s",
        "fixed_package_s",
        "whole_table.json",
    )
    assert got_from == [str(rec), str(fixed)]
    assert ref_from[1:] == ["experiments/releases_gen2/DrawSVG-v1/controls/fixed"]
    d = table["on_minus_off"]  # whole episodes − the default
    assert not (d["difference"] > 0 and d["sign_flip_p"] < 0.05)  # amendment 13: no move
    for s in range(3):  # 16 whole episodes of 62 macro-steps, 992 labels
        sel = json.loads((rec / f"selection_seed{s}.json").read_text())
        assert sel["selected"]["env_steps"] == 8928  # 7 936 training + 992 calibration
    cfg = json.loads((rec / "opd_config_seed0.json").read_text())
    assert (cfg["num_trajectories"], cfg["contexts"]) == (16, 992)


def test_amendment_14_randomised_drawsvg_default_recomputes(tmp_path, capsys):
    """The default's DrawSVG-v1 seeds under randomised scenes (amendments 14 and 14b), from the records:
    seed 2 from ``c/`` (the record's epoch-3 weights), seed 0 from ``a/`` (whose seed-2 row, a stopped
    rerun's epoch 1, is discarded), seed 1 from ``b/``; teacher and released are the randomised record's."""
    rec = PUSH.parents[1] / "randomized_eval" / "DrawSVG-v1-default"
    merged = tmp_path / "merged"
    _script("merge_evals").main([str(merged), str(rec / "c"), str(rec / "a"), str(rec / "b")])
    got, ref = (json.loads((d / "paired.json").read_text()) for d in (merged, rec / "merged"))
    got["config"].pop("merged_from"), ref["config"].pop("merged_from")
    assert got == ref
    record = json.loads((GEN2 / "DrawSVG-v1" / "controls" / "fixed" / "paired.json").read_text())
    assert (
        got["config"]["policy_fingerprints"] == record["config"]["policy_fingerprints"]
    )  # same weights
    stale = json.loads((rec / "a" / "paired.json").read_text())["config"]["policy_fingerprints"]
    assert stale["fixed_package_s2"] != record["config"]["policy_fingerprints"]["fixed_package_s2"]
    out = _script("opd_table").main([str(merged), "--prefix", "fixed_package_s"])
    assert out == json.loads((rec / "opd_table.json").read_text())
    _same_reference_rows(got, PUSH.parents[1] / "randomized_eval" / "DrawSVG-v1")


_PACKAGE_ROWS = {  # record: (sources merged in order, candidate prefix, default prefix, table, env steps)
    "DrawSVG-v1/controls/wide": (
        ["a", "b", "../fixed"],
        "fixed_package_wide_s",
        "fixed_package_s",
        "wide_table.json",
        15680,
    ),
    "PushCube-v1/controls/wide": (
        [".", "../fixed_ao"],
        "fixed_package_wide_s",
        "fixed_package_ao_s",
        "wide_table.json",
        15680,
    ),
    "DrawSVG-v1/controls/joint_package": (
        ["a", "b", "../fixed"],
        "fixed_package_joint_s",
        "fixed_package_s",
        "joint_table.json",
        8000,
    ),
    "PullCube-v1-60k/controls/joint_package": (
        [".", "../fixed_ao"],
        "fixed_package_joint_s",
        "fixed_package_ao_s",
        "joint_table.json",
        8000,
    ),
    "PushCube-v1/controls/joint_package": (
        [".", "../fixed_ao"],
        "fixed_package_joint_s",
        "fixed_package_ao_s",
        "joint_table.json",
        8000,
    ),
    "DrawSVG-v1/controls/shared": (
        ["a", "b", "../fixed"],
        "fixed_package_shared_s",
        "fixed_package_s",
        "shared_table.json",
        8000,
    ),
    "PushCube-v1/controls/shared": (
        [".", "../fixed_ao"],
        "fixed_package_shared_s",
        "fixed_package_ao_s",
        "shared_table.json",
        8000,
    ),
}


@pytest.mark.parametrize("folder", sorted(_PACKAGE_ROWS))
def test_amendments_15_17_19_package_rows_recompute(folder, tmp_path, capsys):
    """A candidate package's seeds against the default's, from the records (OPD_PROTOCOL.md amendments 15,
    17 and 19): the merge of this host's evaluation with the record's default rows, the candidate − default
    table, each seed against the released student, and the training env steps of every seed."""
    rec = GEN2 / folder
    sources, cand, default, table_name, env_steps = _PACKAGE_ROWS[folder]
    _, got_from, ref_from = _recompute_package_rows(
        tmp_path, rec, sources, cand, default, table_name
    )
    assert {len(got_from), len(ref_from)} == {len(sources)}
    for s in range(3):
        sel = json.loads((rec / f"selection_seed{s}.json").read_text())
        assert sel["history"][-1]["env_steps"] == env_steps


def test_amendment_17_reports_joint_against_action_only_on_every_pair():
    """Issue 41: action-only vs joint at the default's package on every packaged pair, each with its p
    (recomputed above); the video term costs success on PushCube-v1 only."""
    d = {
        f: json.loads((GEN2 / f / "controls" / "joint_package" / "joint_table.json").read_text())
        for f in ("DrawSVG-v1", "PushCube-v1", "PullCube-v1-60k")
    }
    sig = {f: t["on_minus_off"]["sign_flip_p"] < 0.05 for f, t in d.items()}
    assert sig == {"DrawSVG-v1": False, "PushCube-v1": True, "PullCube-v1-60k": False}
    assert d["PushCube-v1"]["on_minus_off"]["difference"] < 0  # joint − action-only
    assert all(len(t["on_policy"]) == len(t["off_policy"]) == 3 for t in d.values())


def test_amendment_15_rule_keeps_the_default():
    """Amendment 11's rule on amendment 15's tables (recomputed above): the default moves only if the
    candidate − default is >= 0 on both pairs and > 0 with p < 0.05 on one."""
    d = [
        json.loads((GEN2 / f / "controls" / "wide" / "wide_table.json").read_text())["on_minus_off"]
        for f in ("DrawSVG-v1", "PushCube-v1")
    ]
    moves = all(x["difference"] >= 0 for x in d) and any(
        x["difference"] > 0 and x["sign_flip_p"] < 0.05 for x in d
    )
    assert not moves
    # DrawSVG-v1: the wide package loses
    assert d[0]["difference"] < 0 and d[0]["sign_flip_p"] < 0.05


def test_amendment_20_six_seed_table_recomputes(tmp_path, capsys):
    """PushCube-v1's seeds 3-5 of both arms (amendment 20), merged with amendment 19's seeds 0-2 and
    the default's record: the seeds 3-5 table and the six-seed table D6 equal the committed files."""
    push = GEN2 / "PushCube-v1" / "controls"
    rec = push / "shared6"
    merged = tmp_path / "merged"
    _script("merge_evals").main(
        [str(merged), str(rec / "a"), str(push / "shared"), str(push / "fixed_ao")]
    )
    got, ref = (json.loads((d / "paired.json").read_text()) for d in (merged, rec / "merged"))
    got["config"].pop("merged_from"), ref["config"].pop("merged_from")
    assert got == ref
    table = _script("offpolicy_table").main
    prefixes = ["--on-prefix", "fixed_package_shared_s", "--off-prefix", "fixed_package_ao_s"]
    three = table([str(rec / "a"), str(rec / "a"), *prefixes, "--out", str(tmp_path / "3.json")])
    six = table([str(merged), str(merged), *prefixes, "--out", str(tmp_path / "6.json")])
    assert three == json.loads((rec / "seeds345_table.json").read_text())
    assert six == json.loads((rec / "six_seed_table.json").read_text())
    assert len(six["on_policy"]) == len(six["off_policy"]) == 6
    for arm in ("shared", "default"):
        for s in (3, 4, 5):
            sel = json.loads((rec / f"selection_{arm}_seed{s}.json").read_text())
            assert sel["history"][-1]["env_steps"] == 8000


def test_amendments_19_and_20_keep_the_default():
    """The rule of amendments 19-20: the default takes shared label noise only if it gains on DrawSVG-v1
    (p < 0.05) and loses nothing on PushCube-v1 over six seeds (D6 >= 0). It gains on DrawSVG-v1 and D6
    is below 0, so the packaged default keeps the teacher's own label noise."""
    from torchrl_wamopd.trainers import DEFAULT_RECIPE, OPDConfig

    draw = json.loads((GEN2 / "DrawSVG-v1/controls/shared/shared_table.json").read_text())[
        "on_minus_off"
    ]
    six = json.loads((GEN2 / "PushCube-v1/controls/shared6/six_seed_table.json").read_text())
    d6 = six["on_minus_off"]
    assert draw["difference"] > 0 and draw["sign_flip_p"] < 0.05
    moves = draw["difference"] > 0 and draw["sign_flip_p"] < 0.05 and d6["difference"] >= 0
    assert not moves
    default = OPDConfig(**DEFAULT_RECIPE)
    assert (default.label.label_noise, default.screening.disagreement_noise) == ("independent",) * 2
    gap = json.loads((GEN2 / "DrawSVG-v1/controls/shared/opd_table.json").read_text())[
        "gap_recovery"
    ]
    assert gap >= 0.5  # the candidate's DrawSVG-v1 gap recovery, issue 41's target


def test_controls_sh_resumes_a_run_stopped_part_way(tmp_path):
    """``controls.sh`` skips an OPD run only when its selection is final: ``selected/`` is rewritten
    after every epoch, so a run stopped after epoch 1 (as amendment 14b found one) is resumed, not read
    as finished. Runs written before ``complete`` existed are judged by their last iteration."""
    import subprocess

    from torchrl_wamopd.trainers import OPDConfig

    script = (GEN2 / "controls.sh").read_text()
    func = script[
        script.index("finished() {") : script.index("\n}\n", script.index("finished() {")) + 3
    ]

    def finished(run: Path) -> bool:
        cmd = f"{func}\nfinished {run}"
        return subprocess.run(["bash", "-c", cmd], cwd=ROOT).returncode == 0

    run = tmp_path / "seed0"
    (run / "selected").mkdir(parents=True)
    (run / "config.json").write_text(json.dumps(OPDConfig(epochs=3).to_dict()))
    sel = run / "selected" / "selection.json"
    assert not finished(run)  # no selection yet
    for last, complete, want in [
        (1, None, False),
        (3, None, True),
        (1, False, False),
        (3, True, True),
    ]:
        body = {"history": [{"iteration": i} for i in range(last + 1)]}
        if complete is not None:
            body["complete"] = complete
        sel.write_text(json.dumps(body))
        assert finished(run) is want, (last, complete)
