"""The ``wamopd`` command line: flag values, config files and output folders.

Every case runs the console script's ``main()`` in this process (two in a child process);
``--print-config`` keeps a case from running anything once the config is accepted.
"""

from __future__ import annotations

import os

from _harness import case, cli, cli_subprocess, json_file, tmp, write


def run(*argv):
    """argv + a fresh output folder: the command runs (these fail before any work)."""
    return (*argv, "--out", str(tmp() / "o"))


def pc(*argv):
    """argv + an output folder + --print-config."""
    return (*argv, "--out", str(tmp() / "o"), "--print-config")


# -- eval ---------------------------------------------------------------------------------
@case("cli", "bank", "--banks")
def cli_eval_negative_bank():
    return cli("eval", *pc("--banks", "-1"), culprits=("bank",))


@case("cli", "bank")
def cli_eval_repeated_banks():
    return cli("eval", *pc("--banks", "0", "0"), culprits=("bank",))


@case("cli", "noise-scales", "noise_scales")
def cli_eval_negative_noise_scale():
    return cli("eval", *pc("--noise-scales", "-0.5"), culprits=("noise-scales", "noise_scales"))


@case("cli", "noise-scales", "noise_scales")
def cli_eval_nan_noise_scale():
    return cli("eval", *pc("--noise-scales", "nan"), culprits=("noise-scales", "noise_scales"))


@case("cli", "first-seed", "first_seed")
def cli_eval_negative_first_seed():
    return cli("eval", *pc("--first-seed", "-3"), culprits=("first-seed", "first_seed"))


@case("cli", "max-macro-steps", "max_macro_steps")
def cli_eval_zero_macro_steps():
    return cli("eval", *pc("--max-macro-steps", "0"),
               culprits=("max-macro-steps", "max_macro_steps"))  # fmt: skip


@case("cli", "workers")
def cli_eval_zero_workers():
    return cli("eval", *run("--seeds", "1", "--workers", "0"), culprits=("workers",))


@case("cli", "video")
def cli_eval_negative_video():
    return cli("eval", *pc("--video", "-1"), culprits=("video",))


@case("cli", "adapters")
def cli_eval_adapters_without_equals():
    return cli("eval", *pc("--adapters", "justaname"), culprits=("adapters", "justaname"))


@case("cli", "nothere.safetensors")
def cli_eval_adapters_missing_file():
    return cli("eval", *pc("--adapters", "a=/nonexistent/nothere.safetensors"),
               culprits=("nothere.safetensors",))  # fmt: skip


@case("cli", "no_release_here")
def cli_eval_missing_release_dir():
    return cli("eval", *pc("--release", "/nonexistent/no_release_here"),
               culprits=("no_release_here",))  # fmt: skip


@case("cli", "NoSuchTask")
def cli_eval_unknown_task():
    return cli("eval", *run("--task", "NoSuchTask-v9"), culprits=("NoSuchTask",))


@case("cli", "out")
def cli_eval_out_is_a_file():
    f = write(tmp() / "afile.txt", "x")
    return cli("eval", "--seeds", "1", "--out", str(f), culprits=("afile.txt", "--out"))


@case("cli", "seeds")
def cli_eval_config_seeds_string():
    cfg = json_file({"num_seeds": "twenty"})
    return cli("eval", "--config", str(cfg), *pc(), culprits=("num_seeds",))


# -- opd ----------------------------------------------------------------------------------
@case("cli", "lr")
def cli_opd_zero_lr():
    return cli("opd", *pc("--lr", "0"), culprits=("lr",))


@case("cli", "lr")
def cli_opd_inf_lr():
    return cli("opd", *pc("--lr", "inf"), culprits=("lr",))


@case("cli", "beta0")
def cli_opd_beta0_above_one():
    return cli("opd", *pc("--beta0", "1.5"), culprits=("beta0",))


@case("cli", "ema")
def cli_opd_ema_decay_one():
    return cli("opd", *pc("--ema-decay", "1.0"), culprits=("ema",))


@case("cli", "label-draws", "label_draws")
def cli_opd_zero_label_draws():
    return cli("opd", *pc("--label-draws", "0"), culprits=("label-draws", "label_draws"))


@case("cli", "batch")
def cli_opd_zero_batch():
    return cli("opd", *pc("--batch-size", "0"), culprits=("batch",))


@case("cli", "contexts")
def cli_opd_contexts_below_trajectories():
    return cli("opd", *pc("--contexts", "3", "--trajectories", "8"),
               culprits=("contexts", "trajectories"))  # fmt: skip


@case("cli", "label-noise-scale", "label_noise_scale")
def cli_opd_negative_label_noise_scale():
    return cli("opd", *pc("--label-noise-scale", "-1"),
               culprits=("label-noise-scale", "label_noise_scale"))  # fmt: skip


@case("cli", "act-noise-scale", "act_noise_scale")
def cli_opd_nan_act_noise_scale():
    return cli("opd", *pc("--act-noise-scale", "nan"),
               culprits=("act-noise-scale", "act_noise_scale"))  # fmt: skip


@case("cli", "seed")
def cli_opd_huge_seed():
    return cli("opd", *pc("--seed", str(2**40)), culprits=("seed",))


@case("cli", "config")
def cli_opd_config_is_directory():
    d = tmp() / "cfgdir"
    d.mkdir()
    return cli("opd", "--config", str(d), *pc(), culprits=("cfgdir",))


@case("cli", "config")
def cli_opd_config_is_list():
    return cli("opd", "--config", str(json_file([1, 2])), *pc(), culprits=("cfg.json",))


@case("cli", "learning_rate")
def cli_opd_config_unknown_key():
    cfg = json_file({"learning_rate": 1e-3})
    return cli("opd", "--config", str(cfg), *pc(), culprits=("learning_rate",))


@case("cli", "penalti")
def cli_opd_config_unknown_nested_key():
    cfg = json_file({"loss": {"penalti": "l2"}})
    return cli("opd", "--config", str(cfg), *pc(), culprits=("penalti",))


@case("cli", "epochs")
def cli_opd_config_epochs_string():
    cfg = json_file({"epochs": "3"})
    return cli("opd", "--config", str(cfg), *pc(), culprits=("epochs",))


@case("cli", "epochs")
def cli_opd_config_epochs_float():
    cfg = json_file({"epochs": 2.5})
    return cli("opd", "--config", str(cfg), *pc(), culprits=("epochs",))


@case("cli", "schema")
def cli_opd_config_future_schema():
    cfg = json_file({"schema": 99})
    return cli("opd", "--config", str(cfg), *pc(), culprits=("schema",))


@case("cli", "cfg.json")
def cli_opd_config_empty_file():
    cfg = write(tmp() / "cfg.json", "")
    return cli("opd", "--config", str(cfg), *pc(), culprits=("cfg.json",))


@case("cli", "cfg.json")
def cli_opd_config_torn_json():
    cfg = write(tmp() / "cfg.json", '{"epochs": 3, "optim": {"lr": ')
    return cli("opd", "--config", str(cfg), *pc(), culprits=("cfg.json",))


@case("cli", "loss")
def cli_opd_config_section_not_object():
    cfg = json_file({"loss": 5})
    return cli("opd", "--config", str(cfg), *pc(), culprits=("loss",))


@case("cli", "screening_seeds")
def cli_opd_config_heldout_screening_seed():
    cfg = json_file({"screening": {"screening_seeds": [1_000_000]}})
    return cli("opd", "--config", str(cfg), *pc(), culprits=("screening_seeds",))


@case("cli", "frames")
def cli_opd_config_from_ppo():
    """A PPOConfig file handed to opd: its keys are not OPDConfig's."""
    cfg = json_file({"frames": 1000, "gamma": 0.99})
    return cli("opd", "--config", str(cfg), *pc(), culprits=("frames", "gamma"))


@case("cli", "cfg.json")
def cli_opd_config_unreadable():
    cfg = json_file({"epochs": 3})
    os.chmod(cfg, 0)
    if os.access(cfg, os.R_OK):  # running as root: permissions do not bite
        write(cfg, "\x00\x01")
    return cli("opd", "--config", str(cfg), *pc(), culprits=("cfg.json",))


# -- compare, ppo, ppo-student, smoke, release, quickstart --------------------------------
@case("cli", "budget")
def cli_compare_zero_budget():
    return cli("compare", *pc("--wam-budgets", "0"), culprits=("budget",))


@case("cli", "train")
def cli_compare_repeated_train_seeds():
    return cli("compare", *pc("--train-seeds", "0", "0"), culprits=("train_seeds", "train-seeds"))


@case("cli", "ppo")
def cli_compare_zero_ppo_points():
    return cli("compare", *pc("--ppo-points", "0"), culprits=("ppo_points", "ppo-points"))


@case("cli", "threads")
def cli_compare_zero_threads():
    return cli("compare", *pc("--threads", "0"), culprits=("threads",))


@case("cli", "gamma")
def cli_ppo_gamma_above_one():
    return cli("ppo", *pc("--gamma", "1.5"), culprits=("gamma",))


@case("cli", "lambda")
def cli_ppo_negative_gae_lambda():
    return cli("ppo", *pc("--gae-lambda", "-0.1"), culprits=("lambda",))


@case("cli", "frames")
def cli_ppo_frames_below_batch():
    return cli("ppo", *pc("--frames", "10", "--frames-per-batch", "100"), culprits=("frames",))


@case("cli", "minibatches")
def cli_ppo_zero_minibatches():
    return cli("ppo", *pc("--num-minibatches", "0"), culprits=("minibatches",))


@case("cli", "rank")
def cli_ppo_student_zero_rank():
    return cli("ppo-student", *pc("--lora-rank", "0"), culprits=("rank",))


@case("cli", "nothere_adapters")
def cli_ppo_student_missing_init_adapters():
    return cli("ppo-student", *run("--init-adapters", "/nonexistent/nothere_adapters.st"),
               culprits=("nothere_adapters",))  # fmt: skip


@case("cli", "steps")
def cli_smoke_zero_steps():
    return cli("smoke", *pc("--steps", "0"), culprits=("steps",))


@case("cli", "image")
def cli_smoke_bad_image_size():
    return cli("smoke", *pc("--image-size", "0"), culprits=("image",))


@case("cli", "demos")
def cli_release_zero_demos():
    return cli("release", *pc("--num-demos", "0"), culprits=("demos",))


@case("cli", "teacher")
def cli_release_negative_teacher_steps():
    return cli("release", *pc("--teacher-steps", "-1"), culprits=("teacher",))


@case("cli", "nothere_codec")
def cli_train_teacher_missing_codec():
    return cli("train-teacher", *pc("--codec", "/nonexistent/nothere_codec"),
               culprits=("nothere_codec",))  # fmt: skip


@case("cli", "seeds")
def cli_quickstart_zero_seeds():
    return cli("quickstart", *pc("--seeds", "0"), culprits=("seeds",))


@case("cli", "missing_recipe")
def cli_quickstart_missing_opd_config():
    return cli("quickstart", *pc("--opd-config", "/nonexistent/missing_recipe.json"),
               culprits=("missing_recipe",))  # fmt: skip


# -- the real console script, in a child process ------------------------------------------
@case("cli", "bank")
def cli_subprocess_eval_negative_bank():
    return cli_subprocess("eval", *pc("--banks", "-2"), culprits=("bank",))


@case("cli", "penalti")
def cli_subprocess_opd_unknown_nested_key():
    cfg = json_file({"loss": {"penalti": "l2"}})
    return cli_subprocess("opd", "--config", str(cfg), *pc(), culprits=("penalti",))
