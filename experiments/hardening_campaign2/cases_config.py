"""Configuration dataclasses and constructors: wrong types, out-of-range, contradictions."""

from __future__ import annotations

import math

from _harness import case, tiny_cfg, tiny_model


def wam(**kw):
    from torchrl_wamopd.models import WAMConfig

    base = dict(num_blocks=1, width=16, num_heads=2, history=2, chunk=2, action_dim=3,
                latent_channels=2, latent_size=4, proprio_dim=4, task_cond_dim=3)  # fmt: skip
    return WAMConfig(**{**base, **kw})


# -- WAMConfig / CodecConfig --------------------------------------------------------------
@case("config", "patch_size", "latent_size")
def wam_patch_does_not_divide_latent():
    wam(latent_size=6, patch_size=4)


@case("config", "mlp_ratio")
def wam_zero_mlp_ratio():
    wam(mlp_ratio=0.0)


@case("config", "mlp_ratio")
def wam_nan_mlp_ratio():
    wam(mlp_ratio=math.nan)


@case("config", "history_actions")
def wam_history_actions_string():
    wam(history_actions="yes")


@case("config", "plan_frames")
def wam_zero_plan_frames():
    wam(plan_frames=0)


@case("config", "proprio_dim")
def wam_negative_proprio_dim():
    wam(proprio_dim=-2)


@case("config", "image_size")
def codec_image_not_power_of_two():
    from torchrl_wamopd.models import CodecConfig

    CodecConfig(image_size=48, latent_size=8)


@case("config", "camera_fov")
def codec_negative_fov():
    from torchrl_wamopd.models import CodecConfig

    CodecConfig(camera_fov=-1.0)


@case("config", "hidden")
def codec_zero_hidden():
    from torchrl_wamopd.models import CodecConfig

    CodecConfig(hidden=0)


# -- model / module constructors ----------------------------------------------------------
@case("config", "video_steps")
def model_zero_video_steps():
    from torchrl_wamopd.modules import WorldActionModel

    WorldActionModel(tiny_cfg(), sampler="euler", video_steps=0)


@case("config", "action_steps")
def model_float_action_steps():
    from torchrl_wamopd.modules import WorldActionModel

    WorldActionModel(tiny_cfg(), sampler="euler", action_steps=2.5)


@case("config", "video_shift")
def model_nan_video_shift():
    from torchrl_wamopd.modules import WorldActionModel

    WorldActionModel(tiny_cfg(), video_shift=math.nan)


@case("config", "sigma_data")
def model_zero_sigma_data():
    from torchrl_wamopd.modules import WorldActionModel

    WorldActionModel(tiny_cfg(), sampler="consistency", sigma_data=0.0)


@case("config", "keys")
def model_keys_wrong_type():
    from torchrl_wamopd.modules import WorldActionModel

    WorldActionModel(tiny_cfg(), keys={"proprio": "p"})


@case("config", "fresh_noise")
def policy_fresh_noise_string():
    from torchrl_wamopd.modules import WAMPolicy

    WAMPolicy(tiny_model(), fresh_noise="no")


@case("config", "generator")
def policy_generator_wrong_type():
    from torchrl_wamopd.modules import WAMPolicy

    WAMPolicy(tiny_model(), generator=123)


@case("config", "rank")
def lora_zero_rank():
    from torchrl_wamopd.modules import apply_joint_lora

    apply_joint_lora(tiny_model(), rank=0)


@case("config", "dropout")
def lora_dropout_above_one():
    from torchrl_wamopd.modules import apply_joint_lora

    apply_joint_lora(tiny_model(), rank=2, dropout=1.5)


@case("config", "blocks")
def lora_block_out_of_range():
    from torchrl_wamopd.modules import apply_joint_lora

    apply_joint_lora(tiny_model(), rank=2, blocks=[5])


@case("config", "alpha")
def lora_negative_alpha():
    from torchrl_wamopd.modules import apply_joint_lora

    apply_joint_lora(tiny_model(), rank=2, alpha=-1.0)


# -- losses -------------------------------------------------------------------------------
@case("config", "plan_mix")
def flow_loss_plan_mix_string():
    from torchrl_wamopd.objectives import WAMFlowMatchingLoss

    WAMFlowMatchingLoss(tiny_model("euler"), plan_mix="half")


@case("config", "video_shift")
def flow_loss_negative_shift():
    from torchrl_wamopd.objectives import WAMFlowMatchingLoss

    WAMFlowMatchingLoss(tiny_model("euler"), video_shift=-1.0)


@case("config", "reduction")
def flow_loss_bad_reduction():
    from torchrl_wamopd.objectives import WAMFlowMatchingLoss

    WAMFlowMatchingLoss(tiny_model("euler"), reduction="average")


@case("config", "reduction")
def opd_loss_bad_reduction():
    from torchrl_wamopd.objectives import OPDLoss

    OPDLoss(tiny_model(), reduction="max")


@case("config", "coeff")
def opd_loss_all_coeffs_zero():
    """Every term weighted zero: nothing to train."""
    from torchrl_wamopd.objectives import OPDLoss

    OPDLoss(tiny_model(), video_coeff=0.0, action_coeff=0.0, flow_coeff=0.0)


@case("config", "teacher")
def consistency_loss_teacher_wrong_type():
    from torchrl_wamopd.objectives import WAMConsistencyLoss

    WAMConsistencyLoss(tiny_model(), teacher="teacher.pt")


# -- OPDConfig / ReleaseConfig / PPO / Compare --------------------------------------------
def opd_config(**flat):
    from torchrl_wamopd.trainers import OPDConfig

    return OPDConfig.from_dict(flat)


@case("config", "context_source")
def opd_config_bad_context_source():
    opd_config(collect={"context_source": "demo"})


@case("config", "label_draws", "label_noise")
def opd_config_draws_need_shared_noise():
    """label_draws > 1 needs label_noise='shared' (the help says so)."""
    opd_config(label={"label_draws": 3, "label_noise": "independent"})


@case("config", "beta_decay")
def opd_config_beta_decay_above_one():
    opd_config(collect={"beta_decay": 1.5})


@case("config", "weight_decay")
def opd_config_negative_weight_decay():
    opd_config(optim={"weight_decay": -0.1})


@case("config", "grad_clip")
def opd_config_zero_grad_clip():
    opd_config(optim={"grad_clip": 0.0})


@case("config", "screening_banks")
def opd_config_negative_screening_bank():
    opd_config(screening={"screening_banks": [-1]})


@case("config", "disagreement_draws")
def opd_config_zero_disagreement_draws():
    opd_config(screening={"disagreement_draws": 0})


@case("config", "collector_backend")
def opd_config_bad_collector_backend():
    opd_config(collect={"collector_backend": "spark"})


@case("config", "task")
def opd_config_task_not_a_string():
    opd_config(task=7)


@case("config", "rounds")
def opd_config_rounds_bool():
    opd_config(rounds=True)


@case("config", "num_demos")
def release_config_zero_demos():
    from torchrl_wamopd.trainers import ReleaseConfig

    ReleaseConfig.from_dict({"demos": {"num_demos": 0}})


@case("config", "image_size")
def release_config_image_not_codec():
    from torchrl_wamopd.trainers import ReleaseConfig

    ReleaseConfig.from_dict({"image_size": 50})


@case("config", "action_chunk")
def release_config_zero_chunk():
    from torchrl_wamopd.trainers import ReleaseConfig

    ReleaseConfig.from_dict({"action_chunk": 0})


@case("config", "entropy_coeff")
def ppo_config_negative_entropy():
    from torchrl_wamopd.baselines import PPOConfig

    PPOConfig(entropy_coeff=-0.5)


@case("config", "hidden")
def ppo_config_empty_hidden():
    from torchrl_wamopd.baselines import PPOConfig

    PPOConfig(hidden=())


@case("config", "init_log_std")
def ppo_config_nan_log_std():
    from torchrl_wamopd.baselines import PPOConfig

    PPOConfig(init_log_std=math.nan)


@case("config", "control_mode")
def ppo_config_bad_control_mode():
    from torchrl_wamopd.baselines import PPOConfig

    PPOConfig(control_mode="pd_teleport")


@case("config", "critic_lr")
def student_ppo_config_zero_critic_lr():
    from torchrl_wamopd.baselines import StudentPPOConfig

    StudentPPOConfig(critic_lr=0.0)


@case("config", "methods")
def compare_config_unknown_method():
    from torchrl_wamopd.compare import CompareConfig

    CompareConfig(methods=("opd_fixed", "dqn"))


@case("config", "methods")
def compare_config_repeated_methods():
    # (was "no methods": that is documented, the references only of ``--refs-only``)
    from torchrl_wamopd.compare import CompareConfig

    CompareConfig(methods=("opd_fixed", "opd_fixed"))


@case("config", "banks")
def compare_config_banks_string():
    from torchrl_wamopd.compare import CompareConfig

    CompareConfig(banks="01")


@case("config", "tolerance")
def selection_rule_negative_tolerance():
    from torchrl_wamopd.evaluation import SelectionRule

    SelectionRule(tolerance=-0.1)


@case("config", "tolerance_mode")
def selection_rule_bad_mode():
    from torchrl_wamopd.evaluation import SelectionRule

    SelectionRule(tolerance_mode="absolut")


@case("config", "action_disagreement")
def candidate_nan_disagreement():
    from torchrl_wamopd.evaluation import Candidate

    Candidate(name="step_0", action_disagreement=math.nan)


@case("config", "screening_successes")
def candidate_more_successes_than_scenes():
    from torchrl_wamopd.evaluation import Candidate

    Candidate(name="step_0", action_disagreement=0.1, screening_successes=30,
              screening_scenes=10)  # fmt: skip
