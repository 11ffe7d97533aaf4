"""OPDConfig and ReleaseConfig are config trees: few top-level fields, both layouts read."""

import dataclasses
import json
from pathlib import Path

import pytest

from torchrl_wamopd.trainers import OPDConfig, ReleaseConfig
from torchrl_wamopd.trainers.config_tree import SCHEMA_KEY, flat_view

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("cls", [OPDConfig, ReleaseConfig], ids=lambda c: c.__name__)
def test_at_most_15_top_level_fields(cls):
    assert len(dataclasses.fields(cls)) <= 15
    leaves = cls.leaf_owners()
    # every leaf of the flat layout is somewhere (OPDConfig: 42, and label.label_workers;
    # ReleaseConfig: 42, demos.demo_file and tasks)
    expected = {"OPDConfig": 43, "ReleaseConfig": 44}[cls.__name__]
    assert len(leaves) + len(dataclasses.fields(cls)) - len(cls.sections) == expected


@pytest.mark.parametrize(
    "cls,flat",
    [
        (OPDConfig, {"mode": "iterative", "rounds": 3, "lr": 1e-3, "beta_schedule": "constant",
                     "screening_seeds": [900_003], "label_noise": "shared", "label_draws": 4,
                     "lora_rank": 4, "logger": "tensorboard", "act_noise_scale": None}),
        (ReleaseConfig, {"task": "PullCube-v1", "num_demos": 20, "width": 32,
                         "teacher_steps": 5, "student_lr": 1e-3, "noise_scales": [1.0, 0.5],
                         "screening_seeds": [900_001, 900_002], "latent_size": 4}),
    ],
    ids=["OPDConfig", "ReleaseConfig"],
)  # fmt: skip
def test_old_flat_file_loads_to_the_same_values_as_its_nested_form(cls, flat, tmp_path):
    old = cls.from_dict(flat)
    nested = old.to_dict()
    assert nested[SCHEMA_KEY] == cls.schema_version
    assert all(isinstance(nested[name], dict) for name in cls.sections)
    path = tmp_path / "config.json"
    path.write_text(json.dumps(nested))
    assert cls.load(path) == old == cls(**flat)
    full_flat = old.flat_dict()  # every leaf, the layout before sections
    assert cls.from_dict(full_flat) == old and flat_view(nested) == full_flat
    for key, value in flat.items():
        assert full_flat[key] == value


def test_errors_name_the_field_where_it_sits():
    with pytest.raises(ValueError, match=r"^OPDConfig\.optim\.lr must be > 0\.0"):
        OPDConfig(optim={"lr": 0.0})
    with pytest.raises(ValueError, match=r"^ReleaseConfig\.teacher\.plan_mix=1\.5"):
        ReleaseConfig.from_dict({"plan_mix": 1.5})
    with pytest.raises(KeyError, match="unknown OPDConfig fields"):
        OPDConfig.from_dict({"learning_rate": 1.0})
    with pytest.raises(AttributeError, match=r"it is optim\.lr"):
        _ = OPDConfig().lr


def _stored_configs():
    """Every stored config JSON of the repository (config.json, opd / release configs, cards)."""
    out = []
    for top in ("experiments", "docs", "torchrl_wamopd/released"):
        for path in sorted((ROOT / top).rglob("*.json")):
            name = path.name
            if name == "config.json" or "opd_config" in name:
                data = json.loads(path.read_text())
                if isinstance(data, dict) and "opd_config" in data:
                    data = data["opd_config"]
                if isinstance(data, dict) and "contexts" in data:
                    out.append((OPDConfig, path, data))
            elif "release_config" in name or name == "card.json":
                data = json.loads(path.read_text())
                data = data.get("release_config", data) if isinstance(data, dict) else data
                if isinstance(data, dict) and "num_demos" in data:
                    out.append((ReleaseConfig, path, data))
    return out


def test_every_stored_flat_config_loads_to_the_same_values():
    stored = _stored_configs()
    assert any(cls is ReleaseConfig for cls, _, _ in stored)
    for cls, path, data in stored:
        cfg = cls.from_dict(data)
        if "schema" in data:  # a sectioned config, as runs write them: it round-trips exactly
            assert cfg.to_dict() == data, path
        else:
            flat = cfg.flat_dict()
            assert {k: flat[k] for k in data} == data, path
        assert cls.from_dict(cfg.to_dict()) == cfg, path
