"""Files and checkpoints: wrong formats, wrong kinds, permissions, symlinks, folders."""

from __future__ import annotations

import json
import os
import shutil

import torch
from _harness import case, release, tiny_cfg, tiny_codec, tiny_model, tmp, write


def saved_model(sampler="consistency"):
    d = tmp() / "model"
    tiny_model(sampler).save_pretrained(d)
    return d


def saved_codec():
    d = tmp() / "codec"
    tiny_codec().save_pretrained(d)
    return d


def load_model(d):
    from torchrl_wamopd.modules import WorldActionModel

    return WorldActionModel.from_pretrained(d)


# -- checkpoints of models and codecs ------------------------------------------------------
@case("files", "config.json")
def model_load_codec_folder():
    """A codec folder where a model folder is expected."""
    load_model(saved_codec())


@case("files", "codec_config.json", "codec")
def codec_load_model_folder():
    from torchrl_wamopd.models import FrameAutoencoder

    FrameAutoencoder.from_pretrained(saved_model())


@case("files", "model.safetensors")
def model_weights_replaced_by_directory():
    d = saved_model()
    (d / "model.safetensors").unlink()
    (d / "model.safetensors").mkdir()
    load_model(d)


@case("files", "model.safetensors")
def model_weights_are_pickle():
    """A torch.save pickle renamed .safetensors."""
    d = saved_model()
    torch.save(tiny_model().state_dict(), d / "model.safetensors")
    load_model(d)


@case("files", "model.safetensors")
def model_weights_dangling_symlink():
    d = saved_model()
    (d / "model.safetensors").unlink()
    os.symlink(d / "gone.safetensors", d / "model.safetensors")
    load_model(d)


@case("files", "config.json")
def model_config_is_symlink_loop():
    d = saved_model()
    (d / "config.json").unlink()
    os.symlink(d / "config.json", d / "config.json")
    load_model(d)


@case("files", "sampler")
def model_config_unknown_sampler():
    d = saved_model()
    cfg = json.loads((d / "config.json").read_text())
    cfg["sampler"]["sampler"] = "ddim"
    write(d / "config.json", json.dumps(cfg))
    load_model(d)


@case("files", "num_heads", "config.json")
def model_config_field_wrong_type():
    d = saved_model()
    cfg = json.loads((d / "config.json").read_text())
    cfg["network"]["num_heads"] = "2"
    write(d / "config.json", json.dumps(cfg))
    load_model(d)


@case("files", "config.json", "utf")
def model_config_not_utf8():
    d = saved_model()
    (d / "config.json").write_bytes(b"\xff\xfe{\x00}")
    load_model(d)


@case("files", "model", "directory")
def model_save_over_a_file():
    """save_pretrained into a path that is an existing regular file."""
    f = write(tmp() / "notadir", "x")
    tiny_model().save_pretrained(f)


@case("files", "model.safetensors", "readonly")
def model_save_into_readonly_folder_keeps_old():
    """Saving new weights into a read-only folder fails naming the file; old ones survive."""
    d = saved_model()
    before = (d / "model.safetensors").read_bytes()
    os.chmod(d, 0o500)
    try:
        if os.access(d, os.W_OK):
            return "clear"  # root: no permission fault to test (counted as not applicable)
        m = tiny_model()
        with torch.no_grad():
            next(m.parameters()).add_(1.0)
        m.save_pretrained(d)
    finally:
        os.chmod(d, 0o700)
        if (d / "model.safetensors").read_bytes() != before:
            return "data_loss"  # noqa: B012 - the point of the case


@case("files", "model.safetensors", "weights")
def model_weights_of_other_size():
    """Weights of a wider network under this config."""
    from torchrl_wamopd.models import WAMConfig
    from torchrl_wamopd.modules import WorldActionModel

    d = saved_model()
    other = tmp() / "wide"
    cfg = {**tiny_cfg().__dict__, "width": 32}
    WorldActionModel(WAMConfig(**cfg), sampler="consistency").save_pretrained(other)
    shutil.copy(other / "model.safetensors", d / "model.safetensors")
    load_model(d)


# -- adapters -------------------------------------------------------------------------------
@case("files", "adapters", "lora")
def adapters_into_model_without_lora_of_other_rank():
    from torchrl_wamopd.modules import apply_joint_lora, load_lora_adapters, save_lora_adapters

    src = apply_joint_lora(tiny_model(), rank=2)
    f = save_lora_adapters(src, tmp() / "a.safetensors")
    dst = apply_joint_lora(tiny_model(), rank=4)
    load_lora_adapters(dst, f)


@case("files", "a.safetensors")
def adapters_file_is_json():
    from torchrl_wamopd.modules import apply_joint_lora, load_lora_adapters

    f = write(tmp() / "a.safetensors", '{"rank": 2}')
    load_lora_adapters(apply_joint_lora(tiny_model(), rank=2), f)


@case("files", "a.safetensors", "nonfinite", "finite", "nan")
def adapters_with_nan_weights():
    from safetensors.torch import save_file

    from torchrl_wamopd.modules import (
        apply_joint_lora,
        load_lora_adapters,
        lora_state_dict,
        save_lora_adapters,
    )

    m = apply_joint_lora(tiny_model(), rank=2)
    f = save_lora_adapters(m, tmp() / "a.safetensors")
    from torchrl_wamopd.modules import adapter_file_hparams

    meta = adapter_file_hparams(f)
    state = {k: torch.full_like(v, float("nan")) for k, v in lora_state_dict(m).items()}
    save_file(state, str(f), metadata={k: str(v) for k, v in (meta or {}).items()})
    load_lora_adapters(apply_joint_lora(tiny_model(), rank=2), f)


@case("files", "a_dir")
def adapters_path_is_directory():
    from torchrl_wamopd.modules import apply_joint_lora, load_lora_adapters

    d = tmp() / "a_dir"
    d.mkdir()
    load_lora_adapters(apply_joint_lora(tiny_model(), rank=2), d)


@case("files", "lora", "adapter")
def save_adapters_of_model_without_lora():
    from torchrl_wamopd.modules import save_lora_adapters

    save_lora_adapters(tiny_model(), tmp() / "a.safetensors")


# -- releases and cards ---------------------------------------------------------------------
def copied_release():
    from torchrl_wamopd.releases import released_dir

    d = tmp() / "rel"
    shutil.copytree(released_dir("PushCube-v1"), d)
    return d


@case("files", "card.json")
def release_card_is_list():
    from torchrl_wamopd.releases import Release

    d = copied_release()
    write(d / "card.json", "[]")
    Release.load(d)


@case("files", "student")
def release_student_folder_missing():
    from torchrl_wamopd.releases import Release

    d = copied_release()
    shutil.rmtree(d / "student")
    Release.load(d)


@case("files", "teacher", "student", "swapped", "sampler")
def release_teacher_and_student_swapped():
    """The student folder holds the teacher (wrong model kind for its role)."""
    from torchrl_wamopd.releases import Release

    d = copied_release()
    shutil.rmtree(d / "student")
    shutil.copytree(d / "teacher", d / "student")
    Release.load(d)


@case("files", "student_noise_scale")
def release_card_negative_temperature():
    from torchrl_wamopd.releases import Release

    d = copied_release()
    card = json.loads((d / "card.json").read_text())
    card.setdefault("deployment", {})["student_noise_scale"] = -1.0
    write(d / "card.json", json.dumps(card))
    Release.load(d).noise_scale("student")


@case("files", "codec", "latent")
def release_codec_of_other_latent_size():
    from torchrl_wamopd.models import CodecConfig, FrameAutoencoder
    from torchrl_wamopd.releases import Release

    d = copied_release()
    shutil.rmtree(d / "codec")
    FrameAutoencoder(CodecConfig(image_size=64, latent_channels=4, latent_size=8)).save_pretrained(
        d / "codec"
    )
    Release.load(d)


@case("files", "release", "role")
def release_policy_unknown_role():
    release().policy("assistant")


@case("files", "demos", "nodemos")
def load_demos_from_empty_folder():
    from torchrl_wamopd.envs import load_demos

    d = tmp() / "nodemos"
    d.mkdir()
    load_demos(d)


@case("files", "demos.json")
def read_demo_metadata_torn():
    from torchrl_wamopd.envs import read_demo_metadata

    d = tmp() / "demos"
    write(d / "demos.json", '{"num_demos": 3,')
    read_demo_metadata(d)


@case("files", "paired.json", "units")
def paired_result_from_json_missing_field():
    from torchrl_wamopd.evaluation import PairedResult

    f = write(tmp() / "paired.json", json.dumps({"policies": ["a"]}))
    PairedResult.from_json(f)


@case("files", "paired.json")
def paired_result_from_json_is_directory():
    from torchrl_wamopd.evaluation import PairedResult

    d = tmp() / "paired.json"
    d.mkdir()
    PairedResult.from_json(d)
