"""Bad input is refused early, by this project, with an error naming what is wrong (issue #22).

Each case checks the error type, that the message names the argument / key / file,
and (where something could be written) that nothing else changed.
"""

import json
import math
import os

import pytest
import torch
from tensordict import TensorDict

from torchrl_wamopd.baselines import PPOConfig, StudentPPOConfig
from torchrl_wamopd.cli import build_parser, main, resolve_config
from torchrl_wamopd.models import WAMConfig
from torchrl_wamopd.modules import (
    LockedNoiseBank,
    WorldActionModel,
    adapter_file_hparams,
    apply_joint_lora,
    load_lora_adapters,
    lora_state_dict,
    save_lora_adapters,
)
from torchrl_wamopd.modules.lora import lora_hparams
from torchrl_wamopd.objectives import OPDLoss
from torchrl_wamopd.trainers import OPDConfig, OPDTrainer
from torchrl_wamopd.trainers.config_tree import flat_view
from torchrl_wamopd.utils import atomic_dir, atomic_write_json, read_json

CFG = WAMConfig(
    num_blocks=2, width=32, num_heads=2, history=2, chunk=2, action_dim=3,
    latent_channels=2, latent_size=4, proprio_dim=4, task_cond_dim=3,
)  # fmt: skip


def _model(**lora):
    torch.manual_seed(0)
    model = WorldActionModel(CFG, sampler="consistency")
    return apply_joint_lora(model, **lora) if lora else model


def _td(b=4):
    g = torch.Generator().manual_seed(0)
    return TensorDict(
        {
            ("history", "latents"): torch.randn(b, 2, 2, 4, 4, generator=g),
            ("history", "actions"): torch.zeros(b, 2, 2, 3),
            ("history", "mask"): torch.ones(b, 2, dtype=torch.bool),
            "proprio": torch.randn(b, 4, generator=g),
            "task_cond": torch.randn(b, 3, generator=g),
            ("teacher", "video_plan"): torch.randn(b, 1, 2, 4, 4, generator=g),
            ("teacher", "action_chunk"): torch.randn(b, 2, 3, generator=g),
        },
        [b],
    )


def _tree(path):
    """{relative path: bytes} of every file under ``path``."""
    return {
        str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()
    }


# ---------------------------------------------------------------------- configs
@pytest.mark.parametrize(
    "field, value, error, words",
    [
        ("epochs", 0, ValueError, ">= 1"),
        ("epochs", 2.5, TypeError, "must be an int"),
        ("batch_size", "4", TypeError, "must be an int"),
        ("contexts", -3, ValueError, ">= 1"),
        ("lr", 0.0, ValueError, "> 0.0"),
        ("lr", float("nan"), ValueError, "finite"),
        ("weight_decay", -0.1, ValueError, ">= 0.0"),
        ("grad_clip", 0.0, ValueError, "> 0.0"),
        ("lora_rank", 0, ValueError, ">= 1"),
        ("video_coeff", -1.0, ValueError, ">= 0.0"),
        ("delta", 0.0, ValueError, "> 0.0"),
        ("penalty", "l1", ValueError, "pseudo_huber"),
        ("mode", "online", ValueError, "fixed_package"),
        ("label_mode", "exact", ValueError, "coherent"),
        ("aggregate", "yes", TypeError, "bool"),
        ("beta0", 1.5, ValueError, "<= 1.0"),
        ("seed", -1, ValueError, "[0, 2**32)"),
        ("seed", 2**32, ValueError, "[0, 2**32)"),
        ("screening_seeds", (1_000_000,), ValueError, "split"),
        ("screening_seeds", (900_001, 900_001), ValueError, "repeated"),
        ("screening_seeds", "900000", TypeError, "sequence"),
        ("screening_banks", (), ValueError, "screening_banks"),
        ("logger", "mlflow", ValueError, "csv"),
        ("grad_interaction_every", -1, ValueError, ">= 0"),
    ],
)
def test_opd_config_names_field_value_and_range(field, value, error, words):
    with pytest.raises(error) as info:
        OPDConfig(**{field: value})
    msg = str(info.value)
    # the field named as it sits in the config tree (``OPDConfig.optim.lr``)
    assert f"OPDConfig.{OPDConfig.field_path(field)}" in msg and words in msg, msg


def test_opd_config_consistency_between_fields():
    with pytest.raises(ValueError, match="rounds = 2 > 1 needs mode='iterative'"):
        OPDConfig(rounds=2)
    with pytest.raises(ValueError, match=r"contexts \(4\) must be >= num_trajectories \(8\)"):
        OPDConfig(contexts=4)


def test_opd_config_files_unknown_keys_and_torn_json(tmp_path):
    with pytest.raises(KeyError, match="bogus"):
        OPDConfig.from_dict({"bogus": 1})
    path = tmp_path / "config.json"
    path.write_text('{"task": "PushCube-v1", "epo')
    with pytest.raises(ValueError, match="config.json is torn or not valid JSON"):
        OPDConfig.load(path)
    path.write_text("[1, 2]")
    with pytest.raises(ValueError, match="JSON object"):
        OPDConfig.load(path)


@pytest.mark.parametrize(
    "cls, field, value, error",
    [
        (PPOConfig, "update.gamma", 1.5, ValueError),
        (PPOConfig, "seed", -1, ValueError),
        (PPOConfig, "hidden", (), TypeError),
        (PPOConfig, "update.lr", -3e-4, ValueError),
        (PPOConfig, "run.eval_episodes", -1, ValueError),
        (PPOConfig, "total_frames", 1.5e5, TypeError),
        (StudentPPOConfig, "critic_lr", 0.0, ValueError),
        (StudentPPOConfig, "seed", 2**32, ValueError),
        (StudentPPOConfig, "lora_alpha", -1.0, ValueError),
        (StudentPPOConfig, "max_macro_steps", 0, ValueError),
    ],
)
def test_ppo_configs_name_the_field(cls, field, value, error):
    with pytest.raises(error, match=f"{cls.__name__}.{field}"):
        cls.from_dict({field.rpartition(".")[2]: value})  # a section's field, flat


# ---------------------------------------------------------------------- env
@pytest.mark.parametrize(
    "kwargs, error, words",
    [
        (dict(task=7), TypeError, "task"),
        (dict(image_size=0), ValueError, "image_size"),
        (dict(action_chunk=2.5), TypeError, "action_chunk"),
        (dict(action_chunk=True), TypeError, "action_chunk"),
        (dict(max_episode_steps=0), ValueError, "max_episode_steps"),
        (dict(seed=-1), ValueError, "ManiSkillEnv seed"),
        (dict(seed=2**40), ValueError, "ManiSkillEnv seed"),
        (dict(relative_actions="yes"), TypeError, "relative_actions"),
        (dict(num_envs=0), ValueError, "num_envs"),
    ],
)
def test_env_constructor_refuses_before_building(kwargs, error, words):
    from torchrl_wamopd.envs import ManiSkillEnv

    kwargs = {"task": "PushCube-v1", **kwargs}
    with pytest.raises(error, match=words):
        ManiSkillEnv(kwargs.pop("task"), obs_mode="state", **kwargs)


def test_env_reset_and_set_seed_refuse_out_of_range_seeds():
    from torchrl_wamopd.envs import ManiSkillEnv

    env = ManiSkillEnv("PushCube-v1", obs_mode="state")
    try:
        with pytest.raises(ValueError, match=r"reset seed must be in \[0, 2\*\*32\)"):
            env.reset(seed=-5)
        with pytest.raises(ValueError, match="reset seed"):
            env.reset(seed=2**63)
        with pytest.raises(TypeError, match="reset seed"):
            env.reset(seed=1.5)
        with pytest.raises(ValueError, match="ManiSkillEnv seed"):
            env.set_seed(-1)
        assert env.reset(seed=2**32 - 1)["scene_seed"].tolist() == [2**32 - 1]
    finally:
        env.close()


# ---------------------------------------------------------------------- noise bank
@pytest.mark.parametrize(
    "call, error, words",
    [
        (lambda: LockedNoiseBank(None), TypeError, "task"),
        (lambda: LockedNoiseBank("PushCube-v1", -1), ValueError, "bank_id"),
        (lambda: LockedNoiseBank("PushCube-v1", True), TypeError, "bank_id"),
        (lambda: LockedNoiseBank("PushCube-v1", 1.0), TypeError, "bank_id"),
        (lambda: _bank().noise(seed=1, role="a", chunk_index=0, shape=(0, 3)), ValueError,
         "shape"),
        (lambda: _bank().noise(seed=1, role="a", chunk_index=0, shape=(2, -3)), ValueError,
         "shape"),
        (lambda: _bank().noise(seed=1.5, role="a", chunk_index=0, shape=(2,)), TypeError,
         "seed"),
        (lambda: _bank().noise(seed=-1, role="a", chunk_index=0, shape=(2,)), ValueError,
         "seed"),
        (lambda: _bank().noise(seed=1, role="a", chunk_index=-2, shape=(2,)), ValueError,
         "chunk_index"),
        (lambda: _bank().noise(seed=1, role="", chunk_index=0, shape=(2,)), TypeError, "role"),
        (lambda: _bank().noise(seed=1, role="a", chunk_index=0, shape=(2,), dtype=torch.int64),
         TypeError, "dtype"),
        (lambda: _bank().batch(seeds=[], chunk_index=0, shapes={"a": (2,)}), ValueError,
         "seeds"),
    ],
)  # fmt: skip
def test_noise_bank_refuses_bad_keys(call, error, words):
    with pytest.raises(error, match=words):
        call()


def _bank():
    return LockedNoiseBank("PushCube-v1", 0)


def test_noise_bank_still_accepts_hash_seeds_and_names():
    # the labeller keys contexts by a 56-bit hash and chunk_index -1; banks may be named
    bank = LockedNoiseBank("PushCube-v1", "teacher")
    a = bank.noise(seed=2**55 + 3, role="teacher_video", chunk_index=-1, shape=(2, 3))
    assert a.shape == (2, 3) and torch.isfinite(a).all()


# ---------------------------------------------------------------------- LoRA
@pytest.mark.parametrize(
    "kwargs, error, words",
    [
        (dict(rank=0), ValueError, "rank"),
        (dict(rank=2.0), TypeError, "rank"),
        (dict(rank=64), ValueError, "width"),
        (dict(rank=2, alpha=-1.0), ValueError, "alpha"),
        (dict(rank=2, dropout=1.0), ValueError, "dropout"),
        (dict(rank=2, blocks=[5]), ValueError, "blocks"),
        (dict(rank=2, blocks="first"), ValueError, "blocks"),
        (dict(rank=2, blocks=[]), ValueError, "blocks"),
    ],
)
def test_apply_joint_lora_refuses_bad_arguments(kwargs, error, words):
    model = _model()
    with pytest.raises(error, match=words):
        apply_joint_lora(model, **kwargs)
    assert not any("lora_" in n for n, _ in model.named_parameters())


def test_apply_joint_lora_refuses_non_models_and_a_second_application():
    with pytest.raises(TypeError, match="WorldActionModel"):
        apply_joint_lora(torch.nn.Linear(2, 2), rank=2)
    with pytest.raises(ValueError, match="already carries"):
        apply_joint_lora(_model(rank=2), rank=2)


def _trained_adapters(tmp_path, **lora):
    model = _model(**lora)
    with torch.no_grad():
        for n, p in model.named_parameters():
            if "lora_" in n:
                p.add_(0.01)  # B != 0: the adapters change the outputs
    return model, save_lora_adapters(model, tmp_path / "adapters.safetensors")


def test_adapter_files_carry_rank_and_alpha(tmp_path):
    from safetensors import safe_open

    model, path = _trained_adapters(tmp_path, rank=2, alpha=4.0)
    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata()
    assert (meta["rank"], meta["alpha"]) == ("2", "4.0")
    assert lora_hparams(model) == {"rank": 2, "alpha": 4.0}
    other = _model(rank=2, alpha=2.0)  # same shapes, other scaling: used to load silently
    before = lora_state_dict(other)
    with pytest.raises(ValueError, match=r"alpha 4.0, the model has rank 2 / alpha 2.0"):
        load_lora_adapters(other, path)
    assert all(torch.equal(before[k], v) for k, v in lora_state_dict(other).items())


def test_load_adapted_reads_the_rank_and_alpha_its_file_records(tmp_path):
    # OPD runs with another rank (e.g. OPDConfig(lora_rank=32)) used to be refused by
    # load_adapted (held-out evaluation, opd_disagreement), which assumed rank 8
    import copy

    from torchrl_wamopd.releases import Release
    from torchrl_wamopd.workflows import load_adapted

    student = copy.deepcopy(Release.load("PushCube-v1").student)
    apply_joint_lora(student, rank=4, alpha=8.0)
    with torch.no_grad():
        for n, p in student.named_parameters():
            if "lora_" in n:
                p.add_(0.01)
    path = save_lora_adapters(student, tmp_path / "adapters.safetensors")
    assert adapter_file_hparams(path) == {"rank": 4, "alpha": 8.0}
    loaded = load_adapted("PushCube-v1", path)
    assert lora_hparams(loaded) == {"rank": 4, "alpha": 8.0}
    theirs = lora_state_dict(student)
    assert all(torch.equal(theirs[k], v) for k, v in lora_state_dict(loaded).items())
    with pytest.raises(ValueError, match=r"adapters of rank 4 / alpha 8.0, the model has rank 8"):
        load_adapted("PushCube-v1", path, rank=8, alpha=16.0)
    with pytest.raises(FileNotFoundError, match="nothing.safetensors"):
        load_adapted("PushCube-v1", tmp_path / "nothing.safetensors")
    (tmp_path / "bad.safetensors").write_bytes(b"not a safetensors file")
    with pytest.raises(ValueError, match="bad.safetensors"):
        adapter_file_hparams(tmp_path / "bad.safetensors")


def _rewrite(path, state, metadata=None):
    from safetensors.torch import save_file

    save_file(state, str(path), metadata=metadata)


def test_adapter_load_is_all_or_nothing(tmp_path):
    model, path = _trained_adapters(tmp_path, rank=2)
    state = lora_state_dict(model)
    last = sorted(state)[-1]
    state[last] = torch.zeros(3, 3)  # one wrong-shaped tensor, the last one copied
    _rewrite(path, state, {"rank": "2", "alpha": "2.0"})
    target = _model(rank=2)
    before = lora_state_dict(target)
    with pytest.raises(ValueError, match=f"adapter {last!r} has shape"):
        load_lora_adapters(target, path)
    after = lora_state_dict(target)
    assert all(torch.equal(before[k], after[k]) for k in before)  # none was overwritten


def test_adapter_load_refuses_nan_missing_keys_and_corrupt_files(tmp_path):
    model, path = _trained_adapters(tmp_path, rank=2)
    state = lora_state_dict(model)
    first = sorted(state)[0]
    nan_state = dict(state)
    nan_state[first] = torch.full_like(state[first], float("nan"))
    _rewrite(path, nan_state, {"rank": "2", "alpha": "2.0"})
    with pytest.raises(ValueError, match="non-finite"):
        load_lora_adapters(_model(rank=2), path)
    _rewrite(path, {k: v for k, v in state.items() if k != first}, {"rank": "2", "alpha": "2.0"})
    with pytest.raises(KeyError, match="missing adapter keys"):
        load_lora_adapters(_model(rank=2), path)
    path.write_bytes(b"\x00" * 16)
    with pytest.raises(ValueError, match="adapters.safetensors"):
        load_lora_adapters(_model(rank=2), path)
    with pytest.raises(ValueError, match="apply_joint_lora"):
        load_lora_adapters(_model(), path)


def test_adapter_files_without_metadata_still_load(tmp_path):
    model, path = _trained_adapters(tmp_path, rank=2)
    _rewrite(path, lora_state_dict(model))  # as written before adapters carried rank / alpha
    target = load_lora_adapters(_model(rank=2), path)
    a, b = lora_state_dict(model), lora_state_dict(target)
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_adapter_save_is_atomic(tmp_path, monkeypatch):
    import safetensors.torch

    model, path = _trained_adapters(tmp_path, rank=2)
    before = path.read_bytes()

    def torn(state, filename, metadata=None):
        with open(filename, "wb") as f:
            f.write(b"half")
        raise OSError("disk full")

    monkeypatch.setattr(safetensors.torch, "save_file", torn)
    with pytest.raises(OSError, match="disk full"):
        save_lora_adapters(model, path)
    assert path.read_bytes() == before


# ---------------------------------------------------------------------- losses
@pytest.mark.parametrize("coeff", ["video_coeff", "action_coeff", "flow_coeff"])
def test_opd_loss_refuses_negative_coefficients(coeff):
    with pytest.raises(ValueError, match=f"OPDLoss {coeff} must be >= 0.0, got -0.5"):
        OPDLoss(_model(), **{coeff: -0.5})


@pytest.mark.parametrize(
    "kwargs, error, words",
    [
        (dict(delta=0.0), ValueError, "delta"),
        (dict(delta=float("inf")), ValueError, "delta"),
        (dict(penalty="l1"), ValueError, "penalty"),
        (dict(reduction="avg"), ValueError, "reduction"),
        (dict(action_only=1), TypeError, "action_only"),
        (dict(generator=0), TypeError, "generator"),
    ],
)
def test_opd_loss_refuses_bad_hyper_parameters(kwargs, error, words):
    with pytest.raises(error, match=words):
        OPDLoss(_model(), **kwargs)


@pytest.mark.parametrize(
    "key, value, expected",
    [
        (("teacher", "action_chunk"), torch.randn(4, 3, 2), "[4, 2, 3]"),  # transposed
        (("teacher", "action_chunk"), torch.randn(4, 1, 3), "[4, 2, 3]"),  # would broadcast
        (("teacher", "video_plan"), torch.randn(4, 2, 1, 4, 4), "[4, 1, 2, 4, 4]"),
        (("teacher", "video_plan"), torch.randn(4, 1, 2, 16), "[4, 1, 2, 4, 4]"),
        (("noise", "action"), torch.randn(4, 6), "[4, 2, 3]"),
        ("action_mask", torch.ones(4, 3, dtype=torch.bool), "[2] or [4, 2]"),
        (("collector", "mask"), torch.ones(4, 2, dtype=torch.bool), "[4] or [4, 1]"),
    ],
)
def test_opd_loss_checks_layout_not_element_count(key, value, expected):
    td = _td()
    td.set(key, value)
    with pytest.raises(ValueError) as info:
        OPDLoss(_model())(td)
    msg = str(info.value)
    assert repr(key) in msg and expected in msg and str(list(value.shape)) in msg, msg


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_opd_loss_refuses_non_finite_labels(bad):
    td = _td()
    td["teacher", "action_chunk"][1, 0, 0] = bad
    with pytest.raises(ValueError, match=r"'action_chunk'\) holds NaN or inf in 1 of 4"):
        OPDLoss(_model())(td)


def test_opd_loss_missing_label_is_a_key_error_and_valid_input_is_finite():
    td = _td().exclude(("teacher", "video_plan"))
    with pytest.raises(KeyError, match="video_plan"):
        OPDLoss(_model())(td)
    out = OPDLoss(_model())(_td())
    assert all(math.isfinite(out[k].item()) for k in ("loss_video", "loss_action", "loss_flow"))


def test_trainer_refuses_wrong_models_and_configs(tmp_path):
    model = _model()
    with pytest.raises(TypeError, match="OPDConfig"):
        OPDTrainer(model, _model(), lambda: None, config={"epochs": 1}, out_dir=tmp_path / "o")
    with pytest.raises(TypeError, match="teacher must be a WorldActionModel"):
        OPDTrainer(model, torch.nn.Linear(2, 2), lambda: None, out_dir=tmp_path / "o")
    with pytest.raises(ValueError, match="same one"):
        OPDTrainer(model, model, lambda: None, out_dir=tmp_path / "o")
    with pytest.raises(TypeError, match="env_fn"):
        OPDTrainer(model, _model(), "PushCube-v1", out_dir=tmp_path / "o")
    assert not (tmp_path / "o").exists()  # nothing written


# ---------------------------------------------------------------------- atomic writes
def test_atomic_json_leaves_the_old_file_when_serialising_fails(tmp_path):
    path = atomic_write_json(tmp_path / "state.json", {"iteration": 1})
    with pytest.raises(TypeError):
        atomic_write_json(path, {"iteration": object()})
    assert read_json(path) == {"iteration": 1}
    assert sorted(os.listdir(tmp_path)) == ["state.json"]


def test_atomic_json_leaves_the_old_file_when_the_write_is_killed(tmp_path, monkeypatch):
    path = atomic_write_json(tmp_path / "state.json", {"iteration": 1})

    def killed(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", killed)
    with pytest.raises(KeyboardInterrupt):
        atomic_write_json(path, {"iteration": 2})
    monkeypatch.undo()
    assert read_json(path) == {"iteration": 1}
    assert sorted(os.listdir(tmp_path)) == ["state.json"]


def test_atomic_dir_keeps_the_old_folder_on_failure(tmp_path):
    target = tmp_path / "iter_001"
    with atomic_dir(target) as d:
        (d / "a").write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_dir(target) as d:
            (d / "a").write_text("new")
            raise RuntimeError("killed")
    assert (target / "a").read_text() == "old"
    assert sorted(os.listdir(tmp_path)) == ["iter_001"]
    with atomic_dir(target) as d:
        (d / "a").write_text("new")
    assert (target / "a").read_text() == "new" and sorted(os.listdir(tmp_path)) == ["iter_001"]


def test_torn_json_names_its_file(tmp_path):
    path = tmp_path / "selection.json"
    path.write_text('{"selected": {"iter')
    with pytest.raises(ValueError, match="selection.json is torn"):
        read_json(path, what="checkpoint selection")
    with pytest.raises(FileNotFoundError, match="nothing.json"):
        read_json(tmp_path / "nothing.json")


# ---------------------------------------------------------------------- CLI
def _resolved(argv):
    parser = build_parser()
    args = parser.parse_args(argv)
    from torchrl_wamopd.utils.cliargs import explicit_dests

    args._explicit = explicit_dests(parser, argv)
    return resolve_config(args)


def test_cli_config_file_wins_over_flags_not_given(tmp_path):
    path = tmp_path / "opd.json"
    path.write_text(json.dumps({"task": "DrawSVG-v1", "mode": "iterative", "rounds": 2}))
    cfg = _resolved(["opd", "--config", str(path), "--out", str(tmp_path / "o")])
    assert (cfg["task"], cfg["mode"], cfg["rounds"]) == ("DrawSVG-v1", "iterative", 2)
    # a flag given on the command line still wins, even at its default value
    cfg = _resolved(["opd", "--config", str(path), "--task", "PushCube-v1", "--out", "x"])
    assert (cfg["task"], cfg["mode"]) == ("PushCube-v1", "iterative")
    # without a file the flags' defaults and the default recipe (one package) apply
    cfg = _resolved(["opd", "--out", "x"])
    assert (cfg["task"], cfg["mode"], cfg["contexts"]) == ("PushCube-v1", "fixed_package", 960)
    cfg = _resolved(["opd", "--out", "x", "--recipe", "paper"])
    assert (cfg["mode"], cfg["rounds"], cfg["contexts"]) == ("fixed_package", 1, 160)


def test_cli_opd_default_recipe_is_the_same_for_every_task(tmp_path):
    """Without --recipe every task gets DEFAULT_RECIPE; no per-task table is left."""
    import torchrl_wamopd.trainers as trainers

    assert not hasattr(trainers, "TASK_RECIPES") and not hasattr(trainers, "default_recipe")
    for task in ("DrawSVG-v1", "PullCube-v1", "PushCube-v1"):
        cfg = flat_view(_resolved(["opd", "--task", task, "--out", "x"]))
        assert (cfg["mode"], cfg["contexts"], cfg["epochs"]) == ("fixed_package", 960, 10)
        assert (cfg["label_noise"], cfg["label_draws"], cfg["act_noise_scale"]) == (
            "independent", 1, None
        )  # fmt: skip
    # the task may come from a --config file: the recipe stays the default
    path = tmp_path / "opd.json"
    path.write_text(json.dumps({"task": "DrawSVG-v1", "lr": 1e-4}))
    cfg = flat_view(_resolved(["opd", "--config", str(path), "--out", "x"]))
    assert (cfg["task"], cfg["contexts"], cfg["lr"]) == ("DrawSVG-v1", 960, 1e-4)


def test_cli_ppo_config_file(tmp_path):
    path = tmp_path / "ppo.json"
    path.write_text(json.dumps({"total_frames": 4000, "gamma": 0.9, "num_workers": 1}))
    cfg = _resolved(["ppo", "--config", str(path), "--seed", "3"])
    assert (cfg["total_frames"], cfg["gamma"], cfg["num_workers"], cfg["seed"]) == (
        4000, 0.9, 1, 3,
    )  # fmt: skip


@pytest.mark.parametrize(
    "argv",
    [
        ["smoke"],
        ["demos", "--out", "X"],
        ["train-codec", "--out", "X"],
        ["train-teacher", "--codec", "D", "--out", "X"],
        ["distill-student", "--codec", "D", "--teacher", "D", "--out", "X"],
        ["release", "--out", "X"],
        ["opd", "--out", "X"],
        ["eval", "--out", "X"],
        ["quickstart", "--out", "X"],
        ["compare", "--out", "X"],
        ["ppo", "--out", "X"],
        ["ppo-student", "--out", "X"],
    ],
)
def test_every_command_prints_its_config_and_writes_nothing(argv, tmp_path, capsys):
    (tmp_path / "d").mkdir()
    names = {"X": str(tmp_path / "out"), "D": str(tmp_path / "d")}
    argv = [names.get(a, a) for a in argv]
    assert main([*argv, "--print-config"]) == 0
    cfg = json.loads(capsys.readouterr().out)
    assert isinstance(cfg, dict) and cfg
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "content, error, words",
    [
        ('{"task": "PushCube-v1", "epo', ValueError, "torn or not valid JSON"),
        ('{"epochz": 3}', KeyError, "epochz"),
        ("[3]", ValueError, "JSON object"),
        ('{"epochs": "3"}', TypeError, "OPDConfig.epochs"),
    ],
)
def test_cli_bad_config_files_are_named_and_nothing_is_written(content, error, words, tmp_path):
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(error, match=words):
        main(["opd", "--config", str(path), "--out", str(tmp_path / "out")])
    assert not (tmp_path / "out").exists()


def test_cli_missing_config_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing.json"):
        main(["opd", "--config", str(tmp_path / "nothing.json"), "--out", str(tmp_path / "o")])


@pytest.mark.parametrize(
    "argv, error, words",
    [
        (["eval", "--seeds", "0"], ValueError, "--seeds"),
        (["eval", "--banks", "0", "0"], ValueError, "repeated banks"),
        (["eval", "--first-seed", "-3"], ValueError, "--first-seed"),
        (["eval", "--adapters", "opd"], ValueError, "NAME=PATH"),
        (["eval", "--adapters", "opd=/no/such.safetensors"], FileNotFoundError, "no such file"),
        (["eval", "--max-macro-steps", "0"], ValueError, "--max-macro-steps"),
        (["eval", "--noise-scales", "-0.5"], ValueError, "--noise-scales"),
        (
            ["eval", "--split", "screening", "--first-seed", "99999", "--seeds", "2"],
            ValueError,
            "screening eval seeds",
        ),
        (["eval", "--noise-scales", "0.6", "0.6"], ValueError, r"\(--noise-scales\) has repeats"),
        (["quickstart", "--contexts", "0"], ValueError, "--contexts"),
        (["opd", "--epochs", "0"], ValueError, "OPDConfig.epochs"),
        (["opd", "--seed", "-1"], ValueError, "OPDConfig.seed"),
        (["ppo", "--seed", "4294967296"], ValueError, "PPOConfig.seed"),
        (["ppo-student", "--lr", "0"], ValueError, "StudentPPOConfig.update.lr"),
        (["smoke", "--steps", "0"], ValueError, "--steps"),
        (["opd", "--release", "/no/such/release"], FileNotFoundError, "--release"),
        (["train-teacher", "--codec", "/no/codec"], FileNotFoundError, "--codec"),
    ],
)
def test_cli_bad_flags_fail_before_writing(argv, error, words, tmp_path):
    out = tmp_path / "out"
    with pytest.raises(error, match=words):
        main([*argv, "--out", str(out)])
    assert not out.exists()


def _stub_opd(monkeypatch):
    calls = []

    def fake(cfg, *, out_dir, release_path=None, resume=False, **kw):
        calls.append(cfg)
        cfg.save(out_dir / "config.json")  # what OPDTrainer writes
        return None, {"history": []}

    monkeypatch.setattr("torchrl_wamopd.workflows.opd_from_release", fake)
    return calls


def test_cli_refuses_an_out_folder_of_another_config(tmp_path, monkeypatch, capsys):
    calls = _stub_opd(monkeypatch)
    out = tmp_path / "run"
    assert main(["opd", "--epochs", "2", "--out", str(out)]) == 0
    record = json.loads((out / "command.json").read_text())
    assert record["resolved_config"]["epochs"] == 2
    before = _tree(out)
    with pytest.raises(ValueError, match=r"another config \(config.json: epochs: 2 -> 3\)"):
        main(["opd", "--epochs", "3", "--out", str(out)])
    assert _tree(out) == before and len(calls) == 1  # nothing ran, nothing changed
    assert main(["opd", "--epochs", "2", "--out", str(out)]) == 0  # same config: fine
    assert main(["opd", "--epochs", "3", "--out", str(out), "--overwrite"]) == 0
    assert OPDConfig.load(out / "config.json").epochs == 3
    with pytest.raises(ValueError, match="pick one"):
        main(["opd", "--out", str(out), "--resume", "--overwrite"])
    capsys.readouterr()


def test_cli_refuses_another_command_in_the_same_folder(tmp_path, monkeypatch):
    _stub_opd(monkeypatch)
    out = tmp_path / "run"
    assert main(["opd", "--out", str(out)]) == 0
    (out / "config.json").unlink()
    with pytest.raises(ValueError, match="'opd' run"):
        main(["quickstart", "--out", str(out)])


def test_a_non_finite_training_step_is_skipped_and_counted():
    from torchrl_wamopd.trainers import OPDOptimizationStepper

    p = torch.nn.Parameter(torch.ones(3))
    opt = torch.optim.AdamW([p], lr=0.1)
    logged = {}

    class _Trainer:
        optimizer = opt

        @staticmethod
        def loss_module(batch):
            scale = batch["scale"]
            return TensorDict({"loss_action": (p * scale).sum()}, [])

    stepper = OPDOptimizationStepper(params=[p], grad_interaction_every=0, clip_norm=1.0,
                                     log_scalars=lambda values, step: logged.update(values))  # fmt: skip
    stepper.step(_Trainer, TensorDict({"scale": torch.tensor(float("nan"))}, []))
    assert torch.equal(p.detach(), torch.ones(3)) and stepper.skipped == 1
    assert logged["train/skipped_nonfinite"] == 1.0
    assert not opt.state  # AdamW's moments were never fed a NaN
    stepper.step(_Trainer, TensorDict({"scale": torch.tensor(1.0)}, []))
    assert not torch.equal(p.detach(), torch.ones(3)) and stepper.skipped == 1
    assert stepper.state_dict() == {"steps": 2, "skipped": 1}


def test_ppo_student_refuses_to_resume_with_another_config_before_writing(tmp_path):
    from torchrl_wamopd.baselines import train_student_ppo

    cfg = StudentPPOConfig(total_frames=12, frames_per_batch=6, update={"num_minibatches": 2})
    torch.save({"config": cfg.to_dict()}, tmp_path / "checkpoint.pt")
    (tmp_path / "config.json").write_text(json.dumps(cfg.to_dict()))
    before = _tree(tmp_path)
    other = StudentPPOConfig(
        total_frames=12, frames_per_batch=6, update={"num_minibatches": 2, "lr": 5e-4}
    )
    with pytest.raises(ValueError, match=r"config differs .* in \['lr'\]"):
        train_student_ppo(other, student=None, codec=None, out_dir=tmp_path, resume=True)
    assert _tree(tmp_path) == before


def test_opd_recipe_layers_under_config_file_and_typed_flags(tmp_path, capsys):
    """--recipe sets its fields; a --config file and the flags typed still win over it."""
    import json as _json

    from torchrl_wamopd.cli import main as cli_main

    cfg = tmp_path / "c.json"
    cfg.write_text(_json.dumps({"lr": 1e-4}))
    argv = ["opd", "--task", "PushCube-v1", "--recipe", "paper", "--config", str(cfg),
            "--contexts", "240", "--print-config", "--out", str(tmp_path / "o")]  # fmt: skip
    assert cli_main(argv) == 0
    out = _json.loads(capsys.readouterr().out)
    out = flat_view(out.get("opd_config", out))  # the config tree's leaves
    # the recipe's trajectories become whole episodes of the release's 20-step horizon
    assert (out["contexts"], out["num_trajectories"], out["lr"]) == (240, 12, 1e-4)
    assert out["mode"] == "fixed_package"  # the paper recipe, not the default
    assert not (tmp_path / "o").exists()
    with pytest.raises(SystemExit):
        cli_main(["opd", "--recipe", "fast", "--print-config", "--out", str(tmp_path / "o")])


@pytest.mark.parametrize(
    "field,value,err,match",
    [
        ("num_demos", 0, ValueError, "num_demos must be >= 1"),
        ("teacher_steps", 2.5, TypeError, "teacher_steps must be an int"),
        ("teacher_lr", 0.0, ValueError, "teacher_lr must be > 0"),
        ("screening_seeds", (1_000_000,), ValueError, "outside its split"),
        ("screening_seeds", (), ValueError, "screening_seeds is empty"),
        ("demo_seed", 899_900, ValueError, "demo split"),
        ("shift_mode", "pixel", ValueError, "shift_mode"),
        ("plan_mix", 1.5, ValueError, "plan_mix"),
    ],
)
def test_release_config_refuses_bad_fields(field, value, err, match):
    from torchrl_wamopd.trainers import ReleaseConfig

    with pytest.raises(err, match=match):
        ReleaseConfig(**{field: value})


def test_release_flag_takes_a_packaged_release_name(tmp_path, monkeypatch, capsys):
    """``--release NAME`` with no folder NAME here reads the packaged release of that name;
    a name that is neither still fails before anything is written, naming the flag."""
    from torchrl_wamopd.releases import released_dir

    monkeypatch.chdir(tmp_path)  # no folder called PushCube-v1 here
    out = tmp_path / "out"
    argv = ["eval", "--release", "PushCube-v1", "--out", str(out), "--print-config"]
    assert main(argv) == 0
    assert json.loads(capsys.readouterr().out)["release"] == str(released_dir("PushCube-v1"))
    with pytest.raises(FileNotFoundError, match="--release NoSuch-v1: no such folder"):
        main(["eval", "--release", "NoSuch-v1", "--out", str(out)])
    assert not out.exists()


def test_release_flag_sets_the_task_and_refuses_another(tmp_path, capsys):
    """``--release DIR`` without ``--task`` runs on the release's own task (not the flag's
    PushCube-v1 default); a ``--task`` the release was not made for is refused, naming both."""
    import shutil

    from torchrl_wamopd.releases import released_dir

    folder = tmp_path / "pull"
    shutil.copytree(released_dir("PullCube-v1"), folder)
    out = tmp_path / "out"
    for command in ("eval", "opd", "quickstart"):
        assert main([command, "--release", str(folder), "--out", str(out), "--print-config"]) == 0
        assert json.loads(capsys.readouterr().out)["task"] == "PullCube-v1", command
        with pytest.raises(
            ValueError, match=r"--task PushCube-v1: the release .*pull.*PullCube-v1"
        ):
            main([command, "--release", str(folder), "--task", "PushCube-v1", "--out", str(out)])
    assert not out.exists()
