"""OPDTrainer on real ManiSkill: fixed package, iterative rounds with beta mixing, resume."""

import argparse
import copy
import json
import math
from pathlib import Path

import pytest
import torch

from torchrl_wamopd.models import FrameAutoencoder, WAMConfig
from torchrl_wamopd.modules import LockedNoiseBank, WorldActionModel, lora_state_dict
from torchrl_wamopd.trainers import OPDConfig, OPDTrainer
from torchrl_wamopd.transforms import TeacherLabeler, make_wam_env

CFG = WAMConfig(
    num_blocks=1,
    width=32,
    num_heads=2,
    history=2,
    chunk=8,
    action_dim=8,
    latent_channels=8,
    latent_size=8,
    proprio_dim=18,
    patch_size=4,
)
TASK = "PushCube-v1"
RECIPES = Path(__file__).resolve().parents[1] / "experiments" / "recipes"


@pytest.fixture(scope="module")
def models():
    torch.manual_seed(0)
    codec = FrameAutoencoder(hidden=8).freeze()
    teacher = WorldActionModel(CFG, sampler="euler", video_steps=2, action_steps=2)
    student = WorldActionModel(copy.deepcopy(teacher.network), sampler="consistency")
    return codec, teacher, student


def _trainer(models, out, *, resume=False, **overrides):
    codec, teacher, student = models
    kw = dict(
        task=TASK,
        num_trajectories=2,
        contexts=6,
        epochs=2,
        batch_size=2,
        lr=1e-3,
        screening_seeds=(),
        calibration_trajectories=0,
        grad_interaction_every=1,
    )
    kw.update(overrides)
    cfg = OPDConfig(**kw)

    def env_fn():
        return make_wam_env(
            TASK, codec=codec, config=CFG, max_macro_steps=cfg.macro_steps_per_trajectory
        )

    return OPDTrainer(
        copy.deepcopy(student),
        teacher,
        env_fn,
        config=cfg,
        out_dir=out,
        progress=False,
        resume=resume,
    )


def _scalars(out):
    root = out / "opd" / "scalars"
    vals = {}
    for f in root.rglob("*.csv"):
        rows = [line.split(",") for line in f.read_text().strip().splitlines()]
        vals[str(f.relative_to(root).with_suffix(""))] = [float(r[-1]) for r in rows]
    return vals


def test_one_step_end_to_end(models, tmp_path):
    """Fast lane: collect 2 macro-steps, label them, one optimiser step, checkpoint."""
    codec, teacher, student = models
    trainer = _trainer(
        models, tmp_path / "run", num_trajectories=1, contexts=2, epochs=1, batch_size=2
    )
    base_before = {
        k: v.clone() for k, v in trainer.student.state_dict().items() if "lora_" not in k
    }
    lora_before = {k: v.clone() for k, v in lora_state_dict(trainer.student).items()}
    summary = trainer.train()
    assert trainer.stepper.steps == 1
    assert [h["iteration"] for h in summary["history"]] == [1]
    assert summary["history"][0]["env_steps"] == 2 * CFG.chunk
    assert len(trainer.replay_buffer) == 2
    stored = trainer.replay_buffer.storage[:2]
    assert stored["teacher", "action_chunk"].shape == (2, CFG.chunk, CFG.action_dim)
    assert torch.isfinite(stored["teacher", "action_chunk"]).all()
    after = trainer.student.state_dict()
    assert all(torch.equal(after[k], v) for k, v in base_before.items())
    assert any(
        not torch.equal(v, lora_before[k]) for k, v in lora_state_dict(trainer.student).items()
    )
    logs = _scalars(tmp_path / "run")
    assert len(logs["train/loss_action"]) == 1 and math.isfinite(logs["train/loss_action"][0])
    assert (tmp_path / "run" / "checkpoints" / "iter_001" / "state.json").exists()


@pytest.mark.slow
def test_fixed_package_trains_only_lora_and_logs(models, tmp_path):
    codec, teacher, student = models
    teacher_before = copy.deepcopy(teacher.state_dict())
    trainer = _trainer(
        models,
        tmp_path / "run",
        screening_seeds=(900_000,),
        screening_banks=(0,),
        selection="screening",
        calibration_trajectories=1,
    )
    base_before = {
        k: v.clone() for k, v in trainer.student.state_dict().items() if "lora_" not in k
    }
    lora_before = {k: v.clone() for k, v in lora_state_dict(trainer.student).items()}
    summary = trainer.train()
    # 2 epochs x ceil(6 / 2) steps
    assert trainer.stepper.steps == 6
    # iteration 0 is the released student, measured before any update
    assert [h["iteration"] for h in summary["history"]] == [0, 1, 2]
    assert summary["before"] == summary["history"][0]
    # one screening unit per iteration: each success is 0 or 1, and the selected entry
    # is the best entry (the released student included) by the predeclared key
    assert all(h["success"] in (0.0, 1.0) for h in summary["history"])
    assert summary["selected"] == max(summary["history"], key=OPDTrainer.selection_key)
    assert math.isfinite(summary["selected"]["calibration_loss"])
    # each term of the calibration loss is kept apart, and they sum to it
    sel = summary["selected"]
    terms = {k: v for k, v in sel.items() if k.startswith("calibration_loss_")}
    assert {"calibration_loss_video", "calibration_loss_action"} <= set(terms)
    assert sum(terms.values()) == pytest.approx(sel["calibration_loss"])
    # only LoRA weights moved; the teacher never did
    after = trainer.student.state_dict()
    assert all(torch.equal(after[k], v) for k, v in base_before.items())
    moved = [
        k for k, v in lora_state_dict(trainer.student).items() if not torch.equal(v, lora_before[k])
    ]
    assert moved
    assert all(torch.equal(teacher.state_dict()[k], v) for k, v in teacher_before.items())
    # labels were stored once, for every context
    stored = trainer.replay_buffer.storage[: len(trainer.replay_buffer)]
    assert len(trainer.replay_buffer) == 6
    assert ("teacher", "action_chunk") in stored.keys(True)
    # logs: finite losses per step, gradient interaction, collection and screening entries
    logs = _scalars(tmp_path / "run")
    for name in (
        "train/loss_video",
        "train/loss_action",
        "train/loss_flow",
        "train/grad_cosine_video_action",
    ):
        assert len(logs[name]) == 6 and all(math.isfinite(v) for v in logs[name]), name
    assert logs["screen/success"] == [h["success"] for h in summary["history"][1:]]
    assert logs["before/success"] == [summary["before"]["success"]]
    assert logs["collect/contexts"] == [6.0]
    run = tmp_path / "run"
    assert (run / "selected" / "adapters.safetensors").exists()
    selection = json.loads((run / "selected" / "selection.json").read_text())
    assert selection["selected"]["iteration"] == summary["selected"]["iteration"]
    for i in (1, 2):
        d = run / "checkpoints" / f"iter_{i:03d}"
        for f in ("adapters.safetensors", "optimizer.pt", "rng.pt", "state.json"):
            assert (d / f).exists(), d / f


@pytest.mark.slow
def test_iterative_rounds_with_linear_beta(models, tmp_path):
    trainer = _trainer(
        models,
        tmp_path / "it",
        mode="iterative",
        rounds=2,
        epochs=1,
        beta_schedule="linear",
        beta0=1.0,
        aggregate=True,
    )
    summary = trainer.train()
    assert len(summary["history"]) == 2
    assert len(trainer.replay_buffer) == 12  # both rounds kept (aggregate=True)
    # round 0: beta = 1 (teacher executes every chunk), round 1: beta = 0
    stored = trainer.replay_buffer.storage[:12]
    executed = stored["teacher_executed"]
    assert executed[:6].all() and not executed[6:].any()
    # 1 epoch per round over the growing buffer: 3 + 6 steps
    assert trainer.stepper.steps == 9
    logs = _scalars(tmp_path / "it")
    assert logs["collect/beta"] == [1.0, 0.0]


@pytest.mark.slow
def test_resume_gives_identical_adapters(models, tmp_path):
    full = _trainer(models, tmp_path / "full")
    full.train()
    part = _trainer(models, tmp_path / "part")
    part.train(max_iterations=1)
    assert part.iteration == 1
    sel = tmp_path / "part" / "selected" / "selection.json"
    assert json.loads(sel.read_text())["complete"] is False  # a stopped run's choice so far
    resumed = _trainer(models, tmp_path / "part", resume=True)
    assert resumed.iteration == 1 and len(resumed.replay_buffer) == 6
    resumed.train()
    assert json.loads(sel.read_text())["complete"] is True
    a, b = lora_state_dict(full.student), lora_state_dict(resumed.student)
    assert a and a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


@pytest.mark.slow
def test_resume_refuses_a_different_config(models, tmp_path):
    t = _trainer(models, tmp_path / "r")
    t.train(max_iterations=1)
    with pytest.raises(ValueError, match="config differs"):
        _trainer(models, tmp_path / "r", resume=True, lr=5e-4)


@pytest.mark.slow
def test_interaction_every_n_steps_need_not_divide_an_epoch(models, tmp_path):
    # 3 steps per epoch, the cosine every 2: epoch 2 computes it at its second step
    # (step 3), which used to crash the Trainer's per-epoch loss averaging.
    trainer = _trainer(models, tmp_path / "run", grad_interaction_every=2)
    trainer.train()
    assert trainer.stepper.steps == 6
    logs = _scalars(tmp_path / "run")
    assert len(logs["train/grad_cosine_video_action"]) == 3  # steps 0, 2, 4
    assert len(logs["train/loss_video"]) == 6


@pytest.mark.slow
def test_disagreement_is_logged_before_and_after_and_selects(models, tmp_path):
    """Fast lane: the default rule measures disagreement at iteration 0 and after each
    iteration, on the screening roll-outs, and selects the lowest one."""
    trainer = _trainer(
        models,
        tmp_path / "run",
        num_trajectories=1,
        contexts=2,
        epochs=2,
        screening_seeds=(900_000,),
        screening_banks=(0,),
        disagreement_draws=2,
    )
    assert trainer.config.screening.selection == "disagreement"
    summary = trainer.train()
    hist = summary["history"]
    assert [h["iteration"] for h in hist] == [0, 1, 2]
    for h in hist:
        assert math.isfinite(h["action_disagreement"]) and h["action_disagreement"] >= 0
        assert math.isfinite(h["plan_disagreement"]) and h["disagreement_contexts"] >= 1
        # K = 2 draws: the averaging floor (teacher spread / K) is logged beside it
        assert math.isfinite(h["action_floor"]) and h["action_floor"] >= 0
        assert h["screening_scenes"] == 1 and h["screening_banks"] == 1
    # one screening scene is below the rule's 10 x 2: disagreement alone decides, and
    # the released student (iteration 0) is a candidate too
    best = min(hist, key=lambda h: h["action_disagreement"])
    assert summary["selected"]["iteration"] == best["iteration"]
    assert summary["before"]["iteration"] == 0
    logs = _scalars(tmp_path / "run")
    assert len(logs["before/action_disagreement"]) == 1
    assert len(logs["screen/action_disagreement"]) == 2
    # screening only reads: the same run without it trains the very same adapters, so a
    # screening-free run's env steps are the collection's alone
    bare = _trainer(models, tmp_path / "bare", num_trajectories=1, contexts=2, epochs=2)
    bare.train()
    a, b = lora_state_dict(trainer.student), lora_state_dict(bare.student)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert bare.env_steps == trainer.env_steps and bare.screen_env_steps == 0
    assert trainer.screen_env_steps > 0


def test_shared_disagreement_noise_screens_with_the_students_own_noise(models, tmp_path):
    """disagreement_noise='shared': the screening number is the teacher's solve from the
    noise the student consumed (one draw, no floor), exactly what
    ``on_policy_disagreement(..., teacher_noise="shared")`` gives for the start."""
    from torchrl_wamopd.evaluation import on_policy_disagreement

    codec, teacher, student = models
    trainer = _trainer(
        models, tmp_path / "run", num_trajectories=1, contexts=2, epochs=1,
        screening_seeds=(900_000,), screening_banks=(0,), disagreement_noise="shared",
    )  # fmt: skip
    start = copy.deepcopy(trainer.student)
    hist = trainer.train()["history"]
    assert [h["iteration"] for h in hist] == [0, 1]
    assert all(h["action_floor"] is None for h in hist)
    ref = on_policy_disagreement(
        start, teacher, trainer.env_fn, [900_000], banks=[0], num_teacher_draws=1,
        teacher_noise="shared", max_macro_steps=2, task=TASK,
    )  # fmt: skip
    assert hist[0]["action_disagreement"] == pytest.approx(ref.action, rel=1e-6)
    with pytest.raises(ValueError, match="disagreement_noise"):
        OPDConfig(task=TASK, disagreement_noise="paired")


def _entry(iteration, disagreement, successes):
    return {"iteration": iteration, "action_disagreement": disagreement,
            "screening_successes": successes, "screening_scenes": 10, "screening_banks": 2}  # fmt: skip


@pytest.mark.parametrize("includes_start", [True, False])
def test_selection_keeps_the_released_student_when_every_update_is_worse(
    models, tmp_path, includes_start
):
    """The rule's candidates include the released student (iteration 0): when both
    trained iterations measure worse, ``selected/`` holds the start's adapters; with
    ``selection_includes_start=False`` the better of the two updates is kept."""
    from safetensors.torch import load_file

    from torchrl_wamopd.modules import save_lora_adapters

    trainer = _trainer(models, tmp_path / "run", selection_includes_start=includes_start)
    save_lora_adapters(trainer.student, trainer.start_adapters_path)
    start = lora_state_dict(trainer.student)
    for it, shift in ((1, 0.1), (2, 0.2)):
        with torch.no_grad():
            for name, p in trainer.student.named_parameters():
                if "lora_B" in name:
                    p.add_(shift)
        save_lora_adapters(
            trainer.student, trainer.checkpoint_dir / f"iter_{it:03d}" / "adapters.safetensors"
        )
    trainer.history = [_entry(0, 0.010, 9), _entry(1, 0.013, 12), _entry(2, 0.012, 11)]
    trainer.write_selection()
    sel = json.loads((tmp_path / "run" / "selected" / "selection.json").read_text())
    chosen = load_file(str(tmp_path / "run" / "selected" / "adapters.safetensors"))
    if includes_start:
        assert sel["selected"]["iteration"] == 0
        assert chosen.keys() == start.keys()
        assert all(torch.equal(chosen[k], start[k]) for k in start)
    else:
        assert sel["selected"]["iteration"] == 2
        assert not all(torch.equal(chosen[k], start[k]) for k in start)
    # a start within the 5 % band loses the tie to the higher screening success
    trainer.history = [_entry(0, 0.0102, 9), _entry(1, 0.0100, 12)]
    assert trainer.select()["selected"]["iteration"] == 1


def test_shared_label_noise_labels_with_the_stored_student_noise(models, tmp_path):
    """Fast lane: with label_noise='shared' the stored teacher label is the teacher's
    solve from exactly the noise the student consumed (and differs from independent)."""
    codec, teacher, student = models
    trainer = _trainer(
        models, tmp_path / "run", num_trajectories=1, contexts=2, epochs=1, label_noise="shared"
    )
    trainer.train()
    stored = trainer.replay_buffer.storage[:2]
    fresh = stored.exclude("teacher").clone()
    again = TeacherLabeler(teacher, noise="shared")(fresh)
    assert torch.equal(again["teacher", "action_chunk"], stored["teacher", "action_chunk"])
    assert torch.equal(again["teacher", "video_plan"], stored["teacher", "video_plan"])
    other = TeacherLabeler(teacher, noise_bank=LockedNoiseBank(TASK, "teacher"))(
        stored.exclude("teacher").clone()
    )
    assert not torch.equal(other["teacher", "action_chunk"], stored["teacher", "action_chunk"])


def test_label_noise_scale_labels_with_the_cooler_teacher(models, tmp_path):
    """Fast lane: label_noise_scale=0.5 stores the teacher's solve from half its locked
    noise (and not the trained sampler's); the flag reaches the config; bad values name it."""
    from torchrl_wamopd.cli.flags import add_opd_arguments, opd_config_from_args

    codec, teacher, student = models
    trainer = _trainer(
        models, tmp_path / "run", num_trajectories=1, contexts=2, epochs=1, label_noise_scale=0.5
    )
    trainer.train()
    stored = trainer.replay_buffer.storage[:2]

    def relabel(scale):
        labeler = TeacherLabeler(teacher, noise_bank=LockedNoiseBank(TASK, "teacher"),
                                 noise_scale=scale)  # fmt: skip
        return labeler(stored.exclude("teacher").clone())["teacher", "action_chunk"]

    assert torch.equal(relabel(0.5), stored["teacher", "action_chunk"])
    assert not torch.equal(relabel(1.0), stored["teacher", "action_chunk"])
    p = argparse.ArgumentParser()
    add_opd_arguments(p)
    args = p.parse_args(["--out", "x", "--config", str(RECIPES / "long_iter.json"),
                         "--label-noise-scale", "0"])  # fmt: skip
    assert opd_config_from_args(args).label.label_noise_scale == 0.0
    with pytest.raises(ValueError, match="label_noise_scale"):
        OPDConfig(label_noise_scale=-0.5)


def test_act_noise_scale_collects_and_trains_on_the_scaled_students_noise(models, tmp_path):
    """Fast lane: act_noise_scale=0.5 collects the first context from half the noise the
    unscaled run drew (the same generator), and stores that scaled noise, from which the
    pre-update student re-solves exactly the stored chunk; the flag reaches the config."""
    from torchrl_wamopd.cli.flags import add_opd_arguments, opd_config_from_args
    from torchrl_wamopd.modules import WAMPolicy

    kw = dict(num_trajectories=1, contexts=2, epochs=1, lr=1e-12)
    runs = {s: _trainer(models, tmp_path / f"s{s}", act_noise_scale=s, **kw) for s in (1.0, 0.5)}
    start = copy.deepcopy(runs[0.5].student)
    stored = {}
    for s, t in runs.items():
        t.train()
        stored[s] = t.replay_buffer.storage[:2]
    keys = list(WAMPolicy(start).noise_shapes)
    for key in keys:  # the first context: same scene, same draw, half the noise
        assert torch.allclose(stored[0.5][key][0], 0.5 * stored[1.0][key][0])
    replay = WAMPolicy(start)(stored[0.5][:1].exclude("action_chunk", "video_plan").clone())
    assert torch.allclose(replay["action_chunk"], stored[0.5][:1]["action_chunk"], atol=1e-5)
    args = add_opd_arguments(argparse.ArgumentParser()).parse_args(
        ["--out", "x", "--act-noise-scale", "0.4"]
    )
    assert opd_config_from_args(args).collect.act_noise_scale == 0.4
    with pytest.raises(ValueError, match="act_noise_scale"):
        OPDConfig(act_noise_scale=-1.0)


def test_label_draws_add_relabelled_copies_with_fresh_student_noise(models, tmp_path):
    """Fast lane: label_draws=3 stores each collected context three times: once with the
    consumed noise, twice with fresh noise from which the (pre-update) student re-solved
    its plan and chunk and the teacher its label; epochs grow to match."""
    from torchrl_wamopd.modules import WAMPolicy

    codec, teacher, student = models
    trainer = _trainer(
        models, tmp_path / "run", num_trajectories=1, contexts=2, epochs=1,
        label_noise="shared", label_draws=3,
    )  # fmt: skip
    trainer.train()
    stored = trainer.replay_buffer.storage[:]
    assert stored.shape[0] == 6 and trainer.stepper.steps == 3
    first, copies = stored[:2], (stored[2:4], stored[4:6])
    for copy_ in copies:
        assert torch.equal(copy_["history", "latents"], first["history", "latents"])
        for key in (("noise", "video"), ("noise", "action"), ("noise", "flow")):
            assert not torch.equal(copy_[key], first[key])
        again = WAMPolicy(student)(copy_.select(*student.in_keys, ("noise", "video"),
                                                ("noise", "action")).clone())  # fmt: skip
        torch.testing.assert_close(again["action_chunk"], copy_["action_chunk"])
        torch.testing.assert_close(again["video_plan"], copy_["video_plan"])
        label = TeacherLabeler(teacher, noise="shared")(copy_.exclude("teacher").clone())
        # labelled in one batch of 6 at write time, here in a batch of 2: float-close
        torch.testing.assert_close(
            label["teacher", "action_chunk"], copy_["teacher", "action_chunk"]
        )
    assert not torch.equal(copies[0]["noise", "action"], copies[1]["noise", "action"])
    assert _scalars(tmp_path / "run")["collect/labelled_contexts"] == [6.0]
    with pytest.raises(ValueError, match="label_draws = 2 > 1 needs label_noise='shared'"):
        OPDConfig(label_draws=2)


def test_ema_policy_collects_and_is_checkpointed_beside_the_raw_adapters(models, tmp_path):
    """With ema_decay the average is the policy: round 2 is collected by the average of
    round 1's optimiser steps (not by the raw adapters), the checkpoint's adapters are
    that average and train_adapters.safetensors the raw weights the optimiser goes on from."""
    from torchrl_wamopd.modules import WAMPolicy, load_lora_adapters
    from torchrl_wamopd.trainers.opd_ema import TRAIN_ADAPTERS

    trainer = _trainer(models, tmp_path / "run", mode="iterative", rounds=2, epochs=1,
                       ema_decay=0.9)  # fmt: skip
    trainer.train()
    ema = trainer.ema
    assert ema.in_model and ema.updates == trainer.stepper.steps == 9  # 3 + 6 (aggregate)
    policy, raw = lora_state_dict(trainer.student), ema.raw_weights()
    for k in policy:
        assert torch.equal(policy[k], ema.shadow[k]), k
    assert any(not torch.equal(policy[k], raw[k]) for k in policy)
    it1 = trainer.checkpoint_dir / "iter_001"
    round2 = trainer.replay_buffer.storage[6:12]
    keys = (*trainer.student.in_keys, ("noise", "video"), ("noise", "action"))
    chunks = {}
    for name in ("adapters.safetensors", TRAIN_ADAPTERS):
        student = load_lora_adapters(copy.deepcopy(trainer.student), it1 / name)
        chunks[name] = WAMPolicy(student)(round2.select(*keys).clone())["action_chunk"]
    torch.testing.assert_close(chunks["adapters.safetensors"], round2["action_chunk"])
    assert not torch.allclose(chunks[TRAIN_ADAPTERS], round2["action_chunk"])
    with pytest.raises(ValueError, match="ema_decay must be < 1"):
        OPDConfig(ema_decay=1.0)


@pytest.mark.slow
def test_resume_with_ema_gives_identical_policy_and_raw_adapters(models, tmp_path):
    kw = dict(mode="iterative", rounds=2, epochs=1, ema_decay=0.9)
    full = _trainer(models, tmp_path / "full", **kw)
    full.train()
    part = _trainer(models, tmp_path / "part", **kw)
    part.train(max_iterations=1)
    resumed = _trainer(models, tmp_path / "part", resume=True, **kw)
    assert resumed.ema.in_model and resumed.ema.updates == 3
    resumed.train()
    for a, b in ((lora_state_dict(full.student), lora_state_dict(resumed.student)),
                 (full.ema.raw_weights(), resumed.ema.raw_weights())):  # fmt: skip
        assert a and a.keys() == b.keys()
        for k in a:
            assert torch.equal(a[k], b[k]), k


def test_teacher_context_source_collects_the_teachers_roll_outs(models, tmp_path):
    """Fast lane: context_source="teacher" is off-policy distillation on the teacher's
    closed-loop roll-outs: the teacher executes every stored step (the executed chunk,
    the next history's last action, is not the student's stored chunk, which the student
    source executes exactly), and env steps are counted as OPD's."""
    kw = dict(num_trajectories=2, contexts=6, epochs=1)
    stored = {}
    for source in ("student", "teacher"):
        trainer = _trainer(models, tmp_path / source, context_source=source, **kw)
        summary = trainer.train()
        assert summary["history"][-1]["env_steps"] == trainer.env_steps == 6 * CFG.chunk
        data = trainer.replay_buffer.storage[: len(trainer.replay_buffer)]
        assert torch.isfinite(data["teacher", "action_chunk"]).all()
        stored[source] = data
    assert stored["teacher"]["teacher_executed"].all()
    assert not stored["student"]["teacher_executed"].any()
    for source, data in stored.items():
        same = data["episode"][1:] == data["episode"][:-1]  # consecutive steps of an episode
        executed = data["history", "actions"][1:, -1][same]
        student_chunk = data["action_chunk"][:-1][same]
        assert same.any()
        gap = (executed - student_chunk).abs().amax(dim=(-1, -2))
        assert (gap == 0).all() if source == "student" else (gap > 0).all(), source


def test_demo_context_source_trains_on_demonstrations_and_counts_their_env_steps(models, tmp_path):
    """Fast lane: context_source="demos" labels contexts of fresh motion-planner demos
    (scenes from DEMO_CONTEXT_SEEDS, histories replaying the demo's chunks); the env
    steps are the planner's and the replay's control steps; without a source it refuses."""
    from torchrl_wamopd.trainers.opd_demos import DEMO_CONTEXT_SEEDS, DemoContextSource

    codec, teacher, student = models
    with pytest.raises(ValueError, match="context_source='demos' needs a demo_source"):
        _trainer(models, tmp_path / "none", context_source="demos")
    source = DemoContextSource(TASK, codec, history=CFG.history, action_chunk=CFG.chunk)
    calls = []

    def counted(contexts, *, seed):
        ctx, steps = source(contexts, seed=seed)
        calls.append((ctx, steps, dict(source.last_stats)))
        return ctx, steps

    cfg = OPDConfig(task=TASK, num_trajectories=2, contexts=6, epochs=1, batch_size=2, lr=1e-3,
                    screening_seeds=(), calibration_trajectories=0, context_source="demos")  # fmt: skip
    trainer = OPDTrainer(copy.deepcopy(student), teacher, lambda: None, config=cfg,
                         out_dir=tmp_path / "demos", progress=False, demo_source=counted)  # fmt: skip
    summary = trainer.train()
    ((ctx, steps, stats),) = calls
    assert stats["planner_steps"] > 0 and stats["replay_steps"] >= 6 * CFG.chunk
    assert steps == stats["planner_steps"] + stats["replay_steps"]
    assert summary["history"][-1]["env_steps"] == trainer.env_steps == steps
    data = trainer.replay_buffer.storage[:6]
    assert all(int(s) in DEMO_CONTEXT_SEEDS for s in data["scene_seed"])
    assert torch.equal(data["history", "latents"], ctx["history", "latents"])
    assert not data["teacher_executed"].any()
    assert torch.isfinite(data["teacher", "action_chunk"]).all()
    first = data["macro_step"].reshape(-1) == 0  # an episode's start: an empty past
    assert first.any() and not data["history", "mask"][first, 0].any()


def test_context_source_and_act_noise_scale_none_are_validated(models, tmp_path):
    """A bad context_source names the field, the value and the allowed ones; None as
    act_noise_scale is the card's temperature, resolved before a trainer is built."""
    with pytest.raises(ValueError) as err:
        OPDConfig(context_source="replay")
    assert str(err.value) == (
        "OPDConfig.collect.context_source must be one of ('student', 'teacher', 'demos'), got 'replay'"
    )
    cfg = OPDConfig(act_noise_scale=None)
    assert OPDConfig.from_dict(cfg.to_dict()) == cfg
    assert cfg.resolved(0.4).collect.act_noise_scale == 0.4
    assert OPDConfig(act_noise_scale=0.7).resolved(0.4).collect.act_noise_scale == 0.7
    with pytest.raises(ValueError, match="act_noise_scale is None"):
        _trainer(models, tmp_path / "run", act_noise_scale=None)


def test_opd_from_release_collects_at_the_cards_student_temperature(tmp_path, monkeypatch):
    """act_noise_scale=None reaches the trainer as the card's deployment.student_noise_scale
    (1.0 for a card without one); a float stays that float."""
    import shutil

    import torchrl_wamopd.workflows as workflows
    from torchrl_wamopd.releases import released_dir

    folder = tmp_path / "release"
    shutil.copytree(released_dir("PushCube-v1"), folder)
    card = json.loads((folder / "card.json").read_text())
    card["deployment"] = {"teacher_noise_scale": 1.0, "student_noise_scale": 0.4}
    (folder / "card.json").write_text(json.dumps(card))
    seen = []

    class Stop(Exception):
        pass

    def fake_trainer(student, teacher, env_fn, *, config, **kw):
        seen.append((config.collect.act_noise_scale, kw.get("demo_source")))
        raise Stop

    monkeypatch.setattr(workflows, "OPDTrainer", fake_trainer)
    for scale, path in ((None, folder), (0.7, folder), (None, None)):
        with pytest.raises(Stop):
            workflows.opd_from_release(OPDConfig(task="PushCube-v1", act_noise_scale=scale),
                                       out_dir=tmp_path / "o", release_path=path)  # fmt: skip
    from torchrl_wamopd.releases import Release

    packaged = Release.load("PushCube-v1").noise_scale("student")  # the packaged card's
    assert [s for s, _ in seen] == [0.4, 0.7, packaged]
    with pytest.raises(Stop):
        workflows.opd_from_release(OPDConfig(task="PushCube-v1", context_source="demos"),
                                   out_dir=tmp_path / "o", release_path=folder)  # fmt: skip
    assert seen[-1][1].task == "PushCube-v1" and seen[-1][1].history == CFG.history
