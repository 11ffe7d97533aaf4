"""Every other analysis script under experiments/ recomputes its committed record.

The companion of ``test_analysis_scripts.py`` (which covers ``experiments/releases_gen2``).
Each script runs on the records committed beside it or under ``docs/results/`` (the
160-unit ``paired.json`` files its protocol's run wrote, the ``selection/`` histories,
the ``compare.json`` records); its output must equal the numbers committed in its
experiment folder, so a change to the statistics, to the record formats or to the public
API the scripts import fails here. Where a script read a run folder (``runs/...``), the
test lays the committed files out in ``tmp_path`` the way the run left them.

The evaluation scripts (``heldout.py``, ``scales.py``, ``diagnostic.py``) roll out
policies in the simulator; here ``Release.load``, ``load_adapted``, ``WAMPolicy`` and
``paired_evaluate`` are replaced by stand-ins, and the test checks that the script, given
its protocol's arguments, asks for exactly the policies, units and reference of the
committed ``paired.json`` and writes its report.
"""

import ast
import importlib
import importlib.util
import json
import shutil
import sys
from pathlib import Path

import pytest
import torch

from torchrl_wamopd.evaluation import PairedResult

ROOT = Path(__file__).resolve().parents[1]
EXP = ROOT / "experiments"
RESULTS = ROOT / "docs" / "results"
DRAW, PULL, PUSH = EXP / "DrawSVG-v1", EXP / "PullCube-v1", EXP / "PushCube-v1"
SIBLINGS = ("analyse", "pair_reports")  # modules the scripts import from their own folder


def _script(path: Path):
    """Import one script as a fresh module (its folder importable, as when run)."""
    old_path, saved = list(sys.path), {k: sys.modules.pop(k) for k in SIBLINGS if k in sys.modules}
    sys.path.insert(0, str(path.parent))
    try:
        name = "hist_" + "_".join(path.relative_to(EXP).with_suffix("").parts).replace("-", "_")
        spec = importlib.util.spec_from_file_location(name, path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
    finally:
        sys.path[:] = old_path
        for k in SIBLINGS:
            sys.modules.pop(k, None)
        sys.modules.update(saved)
    return mod


def _text(path: Path) -> str:
    return path.read_text()


def _lay_out_runs(root: Path, selections: Path) -> Path:
    """``<name>.json`` selection histories -> finished run folders ``<name>/selected/``."""
    for f in sorted(selections.glob("*.json")):
        (root / f.stem / "selected").mkdir(parents=True)
        shutil.copy(f, root / f.stem / "selected" / "selection.json")
        (root / f.stem / ".done").touch()
    return root


def _write_paired(path: Path, config: dict, units: list) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    PairedResult(config, units).to_json(path, summary=False)
    return path


SCRIPTS = sorted(  # every analysis script this file runs
    str(p.relative_to(EXP))
    for p in EXP.rglob("*.py")
    if p.relative_to(EXP).parts[0] not in ("hardening_campaign2", "releases_gen2")
)


def test_the_covered_scripts_are_the_ones_on_disk():
    """A new script under experiments/ needs a test here (or in test_analysis_scripts.py)."""
    assert SCRIPTS == [
        "DrawSVG-v1/noise_draws_choice/noninferiority.py",
        "DrawSVG-v1/opd_default/merge.py",
        "DrawSVG-v1/shared_iter6_choice/host_check.py",
        "DrawSVG-v1/shared_iter6_choice/six_vs_three.py",
        "PullCube-v1/opd_default/analyse.py",
        "PullCube-v1/opd_default/choose.py",
        "PullCube-v1/opd_default/heldout.py",
        "PullCube-v1/opd_default/pair_reports.py",
        "PullCube-v1/opd_recipes/analyse.py",
        "PushCube-v1/compare_default/summarise.py",
        "PushCube-v1/ema_choice/pair_rows.py",
        "PushCube-v1/epochs_confirm/six_seeds.py",
        "PushCube-v1/screen_free/analyse.py",
        "PushCube-v1/screen_free/choose.py",
        "PushCube-v1/screen_free/confirm.py",
        "PushCube-v1/screen_free/scales.py",
        "PushCube-v1/student_temperature/analyse.py",
        "PushCube-v1/student_temperature/decide.py",
        "PushCube-v1/student_temperature/scales.py",
        "PushCube-v1/temperature/decide.py",
        "PushCube-v1/temperature/diagnostic.py",
    ]


@pytest.mark.parametrize("script", SCRIPTS)
def test_scripts_import_only_the_public_api(script):
    """``from torchrl_wamopd.<part> import name``: ``name`` is in that part's ``__all__``."""
    for node in ast.walk(ast.parse((EXP / script).read_text())):
        if isinstance(node, ast.Import):
            bad = [a.name for a in node.names if a.name.startswith("torchrl_wamopd.")]
            assert not bad, f"{script}: import {bad} (import names from a public part)"
        if not isinstance(node, ast.ImportFrom) or not (node.module or "").startswith(
            "torchrl_wamopd"
        ):
            continue
        parts = node.module.split(".")
        assert len(parts) == 2, f"{script}: imports from {node.module}, a module-internal path"
        public = importlib.import_module(node.module).__all__
        for a in node.names:
            assert a.name in public, f"{script}: {a.name} is not in {node.module}.__all__"


# --- DrawSVG-v1


def test_noninferiority_recomputes_the_record(tmp_path, capsys):
    mod = _script(DRAW / "noise_draws_choice" / "noninferiority.py")
    d = DRAW / "noise_draws_choice"
    argv = ["--paired", str(RESULTS / "drawsvg_screen80" / "paired.json"),
            "--incumbent", "shared_iter", "--challenger", "shared_iter_k16",
            "--choice", str(d / "choice.json"), "--out-dir", str(tmp_path)]  # fmt: skip
    out = mod.main([*argv, "--margin", "0.05"])
    assert out == json.loads(_text(d / "noninferiority.json"))
    assert _text(tmp_path / "noninferiority.md") == _text(d / "noninferiority.md")
    assert out["default"] == "shared_iter_k16"
    # no margin: 42 < 44 successes, the incumbent stays
    assert mod.main([*argv, "--margin", "0"])["default"] == "shared_iter"


def test_merge_rebuilds_the_160_unit_report(tmp_path, capsys):
    """Round 14's 80-unit run (more policies) + scenes 40-79 -> the committed 160-unit file."""
    r14 = RESULTS / "drawsvg_opd_round14"
    full = PairedResult.from_json(r14 / "paired_shared_160.json")
    late = [u for u in full.units if u["seed"] >= 1000040]
    cfg = {**full.config, "seeds": sorted({u["seed"] for u in late})}
    b = _write_paired(tmp_path / "b" / "paired.json", cfg, late)
    mod = _script(DRAW / "opd_default" / "merge.py")
    out = tmp_path / "merged" / "paired.json"
    argv = [str(r14 / "paired_80u.json"), str(b), "--policies", *full.policies, "--out", str(out)]
    merged = mod.main(argv)
    assert PairedResult.from_json(out).units == merged.units == full.units
    assert merged.config == full.config
    with pytest.raises(ValueError, match="in an earlier run too"):
        mod.main([str(b), str(b), "--policies", *full.policies, "--out", str(out)])
    cfg["policy_fingerprints"] = {**cfg["policy_fingerprints"], "teacher": "0" * 64}
    _write_paired(b, cfg, late)
    with pytest.raises(ValueError, match="another model"):
        mod.main(argv)


def test_host_check_reproduces_host_check_md(tmp_path, capsys):
    d = DRAW / "shared_iter6_choice"
    runs = _lay_out_runs(tmp_path / "runs", d / "selection")
    recorded = d.parent / "shared_iter_choice" / "selection"
    mod = _script(d / "host_check.py")
    argv = ["--runs", str(runs), "--recorded", str(recorded), "--recorded-runs"]
    assert mod.main([*argv, str(tmp_path / "laid_out")]) is True
    assert capsys.readouterr().out == _text(d / "host_check.md")
    for s in (0, 1, 2):
        got = json.loads(_text(tmp_path / "laid_out" / f"shared_iter_s{s}/selected/selection.json"))
        assert got == json.loads(_text(recorded / f"shared_iter_s{s}.json"))
    # one differing field in round 16's first rounds: a mismatch, nothing laid out for it
    f = runs / "shared_iter6_s1" / "selected" / "selection.json"
    hist = json.loads(_text(f))
    hist["history"][2]["action_disagreement"] += 1e-9
    f.write_text(json.dumps(hist))
    assert mod.main([*argv, str(tmp_path / "again")]) is False
    out = capsys.readouterr().out
    assert "| 1 | 4 | 65 | 2: action_disagreement" in out and "**no**" in out
    assert not (tmp_path / "again" / "shared_iter_s1").exists()
    assert (tmp_path / "again" / "shared_iter_s0" / ".done").exists()


def test_six_vs_three_reproduces_its_md(capsys):
    lines = _script(DRAW / "shared_iter6_choice" / "six_vs_three.py").main()
    assert "\n".join(lines) + "\n" == _text(DRAW / "shared_iter6_choice" / "six_vs_three.md")


# --- PullCube-v1/opd_default and opd_recipes


def test_pair_reports_reproduces_a_committed_pairing(capsys):
    mod = _script(PULL / "opd_default" / "pair_reports.py")
    ref = str(RESULTS / "drawsvg_shared_iter" / "paired.json")
    lines = mod.main([ref, "shared_iter", str(RESULTS / "drawsvg_shared_exact" / "paired.json"),
                      "shared_exact"])  # fmt: skip
    committed = DRAW / "shared_variants_choice" / "exact_vs_coherent.md"
    assert "\n".join(lines) + "\n" == _text(committed)
    with pytest.raises(SystemExit, match="do not cover the same units"):
        mod.main([ref, "shared_iter", str(RESULTS / "drawsvg_screen80" / "paired.json"), "x"])


@pytest.mark.parametrize(
    "paired, recipe, table",
    [
        ("drawsvg_opd_round14/paired_shared_160.json", "scaled_iter_shared",
         DRAW / "opd_default" / "table_scaled_iter_shared"),
        ("drawsvg_opd_round14/paired_80u.json", "scaled_iter_exact",
         DRAW / "opd_default" / "table_scaled_iter_exact_80u"),
        ("pullcube_opd_table/paired.json", "scaled_iter_beta",
         PULL / "opd_table" / "table_scaled_iter_beta"),
    ],
    ids=["drawsvg_shared_160", "drawsvg_exact_80u", "pullcube_beta"],
)  # fmt: skip
def test_heldout_table_recomputes_the_record(tmp_path, capsys, paired, recipe, table):
    mod = _script(PULL / "opd_default" / "analyse.py")
    argv = [str(RESULTS / paired), "--recipe", recipe, "--out", str(tmp_path / "t.json")]
    out = mod.main(argv)
    assert out == json.loads(_text(table.with_suffix(".json")))
    assert capsys.readouterr().out == _text(table.with_suffix(".md"))


def test_heldout_table_reuses_the_teacher_only_where_released_repeats(tmp_path, capsys):
    """``--teacher-from``: opd_recipes' 160-unit run, its students renamed, teacher left out."""
    src = PairedResult.from_json(RESULTS / "pullcube_opd_scaled_160" / "paired.json")
    rename = {f"scaled_s{s}": f"scaled_iter_s{s}" for s in range(3)}
    names = [rename.get(q, q) for q in src.policies if q != "teacher"]
    units = [{**u, "outcomes": {rename.get(q, q): o for q, o in u["outcomes"].items()
                                if q != "teacher"}} for u in src.units]  # fmt: skip
    fps = {rename.get(q, q): f for q, f in src.config["policy_fingerprints"].items()}
    cfg = {**src.config, "policies": names, "policy_fingerprints": fps}
    new = _write_paired(tmp_path / "new" / "paired.json", cfg, units)
    mod = _script(PULL / "opd_default" / "analyse.py")
    old = str(RESULTS / "pullcube_opd_scaled_160" / "paired.json")
    argv = [str(new), "--recipe", "scaled_iter", "--teacher-from", old,
            "--out", str(tmp_path / "t")]  # fmt: skip
    out = mod.main(argv)
    ref = json.loads(_text(PULL / "opd_recipes" / "analysis.json"))  # the same outcomes' table
    assert (out["teacher"], out["released"]) == (145, 97)
    assert out["teacher_source"].startswith(f"reused from {old}")
    assert [r["success"] for r in out["rows"]] == [117, 103, 122]
    assert out["mean_difference_pp"] == pytest.approx(100 * ref["mean_diff"], abs=1e-12)
    assert out["mean_ci_pp"] == pytest.approx([100 * x for x in ref["ci"]], abs=1e-12)
    units[3]["outcomes"]["released"]["macro_steps"] += 1
    _write_paired(new, cfg, units)
    with pytest.raises(SystemExit, match="released outcomes differ"):
        mod.main(argv)


@pytest.mark.parametrize(
    "folder, selections, candidates",
    [
        (PUSH / "ema_choice", [PUSH / "ema_choice"], ["long_iter", "long_iter_ema"]),
        (DRAW / "shared_iter6_choice", [DRAW / "shared_iter_choice", DRAW / "shared_iter6_choice"],
         ["shared_iter", "shared_iter6"]),
        (DRAW / "noise_draws_choice", [DRAW / "shared_iter_choice", DRAW / "noise_draws_choice"],
         ["shared_iter", "shared_iter_k4", "shared_iter_k16"]),
    ],
    ids=["pushcube_ema", "drawsvg_iter6", "drawsvg_noise_draws"],
)  # fmt: skip
def test_choose_recomputes_the_choice(tmp_path, capsys, folder, selections, candidates):
    runs = [str(_lay_out_runs(tmp_path / f"runs{i}", d / "selection"))
            for i, d in enumerate(selections)]  # fmt: skip
    mod = _script(PULL / "opd_default" / "choose.py")
    argv = ["--runs", *runs, "--candidates", *candidates, "--out-dir", str(tmp_path)]
    out = mod.main([*argv, "--rule", "success", "--incumbent", candidates[0], "--margin", "0.05"])
    assert _text(tmp_path / "choice.json") == _text(folder / "choice.json")
    assert _text(tmp_path / "choice.md") == _text(folder / "choice.md")
    assert out["winner"] == candidates[0]  # every one of these kept the incumbent
    # PROTOCOL.md's own rule on the same selections: the lowest mean disagreement's band
    dis = mod.main([*argv, "--rule", "disagreement"])
    best = min(r["mean_action_disagreement"] for r in dis["rows"])
    band = [r for r in dis["rows"] if r["mean_action_disagreement"] <= best * 1.05]
    assert dis["tied"] == [r["candidate"] for r in band]
    first = min(band, key=lambda r: (-r["mean_screening_success"], r["mean_action_disagreement"]))
    assert dis["winner"] == first["candidate"]


def test_opd_recipes_table_recomputes_the_record(tmp_path, capsys):
    d = PULL / "opd_recipes"
    paired = tmp_path / "eval160" / "paired.json"
    paired.parent.mkdir()
    shutil.copy(RESULTS / "pullcube_opd_scaled_160" / "paired.json", paired)
    out = _script(d / "analyse.py").main(str(paired))
    assert capsys.readouterr().out == _text(d / "eval160_table.md")
    assert _text(paired.with_name("analysis.json")) == _text(d / "analysis.json")
    assert out == json.loads(_text(d / "analysis.json"))


# --- PushCube-v1


def test_compare_default_summary_rows_recompute_the_record(tmp_path, capsys):
    """The six compare records cut to one OPD and one PPO budget (the bootstrap is slow)."""
    keep = {"opd": "opd_iterative@1280", "ppo": "ppo_scratch@10000"}
    for m, point in keep.items():
        for s in (0, 1, 2):
            src = RESULTS / "compare_pushcube_default" / f"{m}_s{s}" / "compare.json"
            rec = json.loads(_text(src))
            rec["points"] = {point: rec["points"][point]}
            (tmp_path / f"{m}_s{s}").mkdir()
            (tmp_path / f"{m}_s{s}" / "compare.json").write_text(json.dumps(rec))
    out_dir = tmp_path / "out"
    out = _script(PUSH / "compare_default" / "summarise.py").main(
        ["--runs", str(tmp_path), "--out-dir", str(out_dir)]
    )
    ref = json.loads(_text(PUSH / "compare_default" / "summary.json"))
    out = json.loads(json.dumps(out, default=str))
    assert out["opd"] == [r for r in ref["opd"] if r["budget"] == 1280]
    assert out["ppo"] == [r for r in ref["ppo"] if r["budget"] == 10000]
    assert out["matched_env_steps"] == [
        m for m in ref["matched_env_steps"] if (m["opd_budget"], m["ppo_budget"]) == (1280, 10000)
    ]
    assert (out["units"], out["teacher"], out["released"]) == (
        ref["units"], ref["teacher"], ref["released"])  # fmt: skip
    md = _text(out_dir / "summary.md").splitlines()
    committed = _text(PUSH / "compare_default" / "summary.md").splitlines()
    rows = [ln for ln in md if ln.startswith(("| 1 |", "| 10,000 |", "| 1 ("))]
    assert len(rows) == 4 and all(ln in committed for ln in rows)
    assert (out_dir / "summary.png").stat().st_size > 0


@pytest.mark.parametrize(
    "paired, argv, folder, stem",
    [
        ("pushcube_ema_choice/paired.json", [], PUSH / "ema_choice", "ema_vs_long_iter"),
        ("pushcube_epochs_confirm/paired.json",
         ["--challenger", "long_iter_e6r8", "--seeds", "3", "4", "5"],
         PUSH / "epochs_confirm", "long_iter_e6r8_vs_teacher"),
    ],
    ids=["ema_vs_long_iter", "e6r8_vs_teacher"],
)  # fmt: skip
def test_pair_rows_recompute_the_record(tmp_path, capsys, paired, argv, folder, stem):
    mod = _script(PUSH / "ema_choice" / "pair_rows.py")
    round16 = str(RESULTS / "pushcube_recipe_choice" / "paired.json")
    out = mod.main([str(RESULTS / paired), "--round16", round16, "--out-dir", str(tmp_path), *argv])
    assert _text(tmp_path / f"{stem}.md") == _text(folder / f"{stem}.md")
    assert _text(tmp_path / f"{stem}.json") == _text(folder / f"{stem}.json")
    assert out["teacher_equals_round16"] is True


def test_six_seeds_recomputes_the_record(tmp_path, capsys):
    mod = _script(PUSH / "epochs_confirm" / "six_seeds.py")
    a = str(RESULTS / "pushcube_epochs_choice" / "rounds8" / "paired.json")
    b = str(RESULTS / "pushcube_epochs_confirm" / "paired.json")
    mod.main([a, b, "--out", str(tmp_path)])
    assert _text(tmp_path / "six_seeds.json") == _text(PUSH / "epochs_confirm" / "six_seeds.json")
    assert "per seed: [108, 110, 125, 101, 101, 103]" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="different units"):
        mod.main([a, str(RESULTS / "drawsvg_screen80" / "paired.json"), "--out", str(tmp_path)])


SF = PUSH / "screen_free"
SF_CASES = {  # part -> (script, its argv but --runs / --out-dir), as in screen_free/run.sh
    "b": ("analyse", ["pushcube_screen_free/heldout/paired.json",
                      "--host", "pushcube_temperature/heldout/paired.json",
                      "--earlier", "pushcube_student_temperature/heldout/paired.json"]),
    "d": ("analyse", ["--part", "d", "pullcube_screen_free/heldout/paired.json",
                      "--host", "pullcube_long_iter_replication/paired.json"]),
    "f": ("analyse", ["--part", "f", "pushcube_screen_free/heldout_act/paired.json",
                      "--host", "pushcube_screen_free/heldout/paired.json",
                      "--twins", "pushcube_screen_free/heldout/paired.json"]),
    "g": ("confirm", ["g", "pushcube_screen_free/heldout_act_g/paired.json",
                      "--host", "pushcube_screen_free/heldout/paired.json",
                      "--pool", "pushcube_screen_free/heldout_act/paired.json"]),
    "h": ("confirm", ["h", "pullcube_screen_free/heldout_act/paired.json",
                      "--host", "pullcube_screen_free/heldout/paired.json",
                      "--twins", "pullcube_screen_free/heldout/paired.json"]),
}  # fmt: skip


@pytest.mark.parametrize("part", sorted(SF_CASES))
def test_screen_free_parts_recompute_the_record(tmp_path, capsys, part):
    script, argv = SF_CASES[part]
    argv = [str(RESULTS / x) if x.endswith(".json") else x for x in argv]
    runs = _lay_out_runs(tmp_path / "runs", SF / "selection")
    out = _script(SF / f"{script}.py").main(
        [*argv, "--runs", str(runs), "--out-dir", str(tmp_path)]
    )
    assert _text(tmp_path / f"part_{part}.md") == _text(SF / f"part_{part}.md")
    assert _text(tmp_path / f"part_{part}.json") == _text(SF / f"part_{part}.json")
    assert out["reaches_teacher"] is (out["total"] >= out["needed"])


def test_screen_free_and_its_host_must_hold_the_same_references(tmp_path, capsys):
    mod = _script(SF / "analyse.py")
    with pytest.raises(SystemExit, match="teacher's outcomes differ"):
        mod.load_checked(str(RESULTS / "pushcube_screen_free" / "heldout" / "paired.json"),
                         str(RESULTS / "pushcube_opd_long" / "paired.json"))  # fmt: skip


def test_screen_free_choose_recomputes_the_choice(tmp_path, capsys):
    mod = _script(SF / "choose.py")
    out = tmp_path / "choice.json"
    choice = mod.main([str(RESULTS / "pushcube_screen_free" / "screening" / "paired.json"),
                       "--earlier", str(PUSH / "student_temperature" / "choice.json"),
                       "--out", str(out)])  # fmt: skip
    assert _text(out) == _text(SF / "choice.json")
    assert choice["s_dep"] == 0.4 and choice["totals"]["0.4"] == 351


def test_student_temperature_part_b_recomputes_the_record(tmp_path, capsys):
    d = PUSH / "student_temperature"
    _script(d / "analyse.py").main([
        str(RESULTS / "pushcube_student_temperature" / "heldout" / "paired.json"),
        str(RESULTS / "pushcube_temperature" / "heldout" / "paired.json"),
        "--out-dir", str(tmp_path),
    ])  # fmt: skip
    assert _text(tmp_path / "part_b.md") == _text(d / "part_b.md")
    assert _text(tmp_path / "part_b.json") == _text(d / "part_b.json")


@pytest.mark.parametrize(
    "script, paired",
    [
        (PUSH / "student_temperature" / "decide.py", "pushcube_student_temperature/screening"),
        (PUSH / "temperature" / "decide.py", "pushcube_temperature/diagnostic"),
    ],
    ids=["student_temperature", "temperature"],
)
def test_decide_recomputes_the_choice(tmp_path, capsys, script, paired):
    out = tmp_path / "choice.json"
    choice = _script(script).main([str(RESULTS / paired / "paired.json"), "--out", str(out)])
    assert _text(out) == _text(script.parent / "choice.json")
    assert choice["run_part_b"] is (choice["gain"] >= choice["margin"])


# --- the evaluation scripts, with stand-ins for the release and the simulator


class _Module:
    def __init__(self, name):
        self.name, self.config = name, None


class _Policy:
    def __init__(self, module, noise_scale=1.0):
        self.module, self.noise_scale = module, noise_scale


def _stand_ins(monkeypatch, mod, record: Path, horizon=37):
    """Replace the release, adapters, policies and the evaluator; return the call log."""
    rel = type("Rel", (), {"teacher": _Module("teacher"), "student": _Module("student"),
                           "codec": torch.nn.Linear(2, 2), "horizon": horizon})()  # fmt: skip
    calls = {"release": rel, "adapted": {}}

    def load(task):
        calls["task"] = task
        return rel

    def load_adapted(task, path):
        calls["adapted"][str(path)] = m = _Module(Path(path).parts[-3])
        return m

    def evaluate(policies, spec, *, reference, out_path, cached=()):
        calls.update(policies=policies, spec=spec, reference=reference, out_path=out_path,
                     cached=tuple(cached))  # fmt: skip
        return PairedResult.from_json(record)

    monkeypatch.setattr(torch, "set_num_threads", lambda n: None)  # the scripts set 1
    monkeypatch.setattr(mod, "Release", type("R", (), {"load": staticmethod(load)}))
    monkeypatch.setattr(mod, "paired_evaluate", evaluate)
    for name, fake in (("load_adapted", load_adapted), ("WAMPolicy", _Policy)):
        if hasattr(mod, name):
            monkeypatch.setattr(mod, name, fake)
    if hasattr(mod, "save_plan_strips"):
        monkeypatch.setattr(mod, "save_plan_strips", lambda *a, **k: calls.update(strips=a[1]))
    return calls


def _check_call(calls, record: Path, out: Path, *, horizon=37, models=True):
    """The evaluator was asked for the record's policies, units and reference."""
    cfg = PairedResult.from_json(record).config
    spec = calls["spec"]
    assert list(calls["policies"]) == cfg["policies"]
    assert calls["reference"] == cfg["reference"]
    assert [spec.task] == cfg["tasks"] == [calls["task"]]
    assert list(spec.seeds) == cfg["seeds"] and list(spec.noise_banks) == cfg["banks"]
    assert spec.max_macro_steps == horizon
    assert calls["cached"] == tuple(cfg.get("cached", ()))
    assert calls["out_path"] == out / ("paired.json" if spec.cache is None else "paired_run.json")
    assert _text(out / "paired.md") == _text(record.with_name("paired.md"))
    rel = calls["release"]
    for name, p in calls["policies"].items() if models else ():
        base, _, scale = name.partition("@")
        if scale:  # a policy at a deployment noise scale
            assert isinstance(p, _Policy) and p.noise_scale == float(scale)
            p = p.module
        if base in ("teacher", "released"):
            assert p is (rel.teacher if base == "teacher" else rel.student)
        else:
            assert p.name == base and isinstance(p, _Module)


def _runs(root: Path, names) -> Path:
    for n in names:
        (root / n / "selected").mkdir(parents=True)
        (root / n / "selected" / "adapters.safetensors").write_bytes(b"")
    return root


@pytest.mark.parametrize("cache", [False, True], ids=["screen80", "heldout_cached"])
def test_heldout_asks_for_the_recorded_evaluation(tmp_path, monkeypatch, capsys, cache):
    mod = _script(PULL / "opd_default" / "heldout.py")
    out = tmp_path / "out"
    if cache:  # DrawSVG-v1/shared_iter6_choice: run.sh heldout (teacher, released cached)
        record = RESULTS / "drawsvg_shared_iter6" / "paired.json"
        runs = _runs(tmp_path / "runs", [f"shared_iter6_s{s}" for s in range(3)])
        argv = ["--recipe", "shared_iter6", "--cache", str(tmp_path / "cache"),
                "--seed-cache-from", str(record)]  # fmt: skip
    else:  # DrawSVG-v1/noise_draws_choice: run.sh screen80
        record = RESULTS / "drawsvg_screen80" / "paired.json"
        runs = _runs(tmp_path / "runs", [f"{r}_s{s}" for r in ("shared_iter", "shared_iter_k16")
                                         for s in range(3)])  # fmt: skip
        argv = ["--split", "screening", "--first-seed", "10", "--seeds", "40", "--no-teacher",
                "--recipe", "shared_iter", "shared_iter_k16"]  # fmt: skip
    calls = _stand_ins(monkeypatch, mod, record)
    mod.main(["--task", "DrawSVG-v1", *argv, "--runs", str(runs), "--out", str(out)])
    _check_call(calls, record, out)
    assert sorted(calls["adapted"]) == sorted(
        str(runs / q / "selected" / "adapters.safetensors") for q in calls["policies"]
        if q not in ("teacher", "released")
    )  # fmt: skip
    assert calls["strips"] == [q for q in calls["policies"] if q not in ("teacher", "released")][0]
    if cache:  # the earlier file's teacher and released outcomes seeded the cache
        assert f"-> {2 * 160} outcomes cached" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="no run folder"):
        mod.main(["--task", "DrawSVG-v1", *argv, "--runs", str(tmp_path), "--out", str(out)])


@pytest.mark.parametrize("split", ["screening", "heldout"])
def test_screen_free_scales_asks_for_the_recorded_evaluation(tmp_path, monkeypatch, capsys, split):
    mod = _script(SF / "scales.py")
    record = RESULTS / "pushcube_screen_free" / split / "paired.json"
    seeds = (0, 1, 2) if split == "screening" else (3, 4, 5)
    runs = _runs(tmp_path / "runs", [f"long_iter_s{s}" for s in seeds])
    students = [f"long_iter_s{s}={runs / f'long_iter_s{s}'}" for s in seeds]
    if split == "screening":  # run.sh screening
        argv = ["--scales", "0.4", "--released-scales", "0.8", "0.6", "0.4"]
    else:  # run.sh heldout, s_dep = 0.4
        argv = ["--scales", "0.4", "1", "--released-scales", "0.4", "--cache", str(tmp_path / "c")]
    calls = _stand_ins(monkeypatch, mod, record)
    out = tmp_path / "out"
    mod.main(["--split", split, *argv, "--students", *students, "--out", str(out)])
    _check_call(calls, record, out)
    with pytest.raises(SystemExit, match="no .*adapters.safetensors"):
        mod.main(["--split", split, *argv, "--students", f"x={tmp_path}", "--out", str(out)])


@pytest.mark.parametrize("split", ["screening", "heldout"])
def test_student_temperature_scales_asks_for_the_recorded_evaluation(
    tmp_path, monkeypatch, capsys, split
):
    mod = _script(PUSH / "student_temperature" / "scales.py")
    record = RESULTS / "pushcube_student_temperature" / split / "paired.json"
    runs = _runs(tmp_path / "runs", [f"long_iter_s{s}" for s in range(3)])
    if split == "screening":  # run.sh screening
        argv = ["--scales", "1", "0.8", "0.6"]
    else:  # run.sh heldout, s_star = 0.6
        argv = ["--scales", "0.6", "--cache", str(tmp_path / "c")]
    calls = _stand_ins(monkeypatch, mod, record)
    out = tmp_path / "out"
    mod.main(["--split", split, *argv, "--runs", str(runs), "--out", str(out)])
    _check_call(calls, record, out)


@pytest.mark.parametrize("split", ["screening", "heldout"], ids=["diagnostic", "teacher_heldout"])
def test_temperature_diagnostic_asks_for_the_recorded_evaluation(
    tmp_path, monkeypatch, capsys, split
):
    mod = _script(PUSH / "temperature" / "diagnostic.py")
    name = "diagnostic" if split == "screening" else "teacher_heldout"
    record = RESULTS / "pushcube_temperature" / name / "paired.json"
    argv = [] if split == "screening" else ["--split", "heldout", "--teacher-only"]
    calls = _stand_ins(monkeypatch, mod, record)
    out = tmp_path / "out"
    mod.main([*argv, "--out", str(out)])
    _check_call(calls, record, out, models=False)
    # diagnostic.py names its policies <who>_s<scale>: the release's teacher or student
    for q, p in calls["policies"].items():
        who, _, scale = q.partition("_s")
        assert p.module is getattr(calls["release"], who) and p.noise_scale == float(scale)
