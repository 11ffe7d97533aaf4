"""Consumers of a release deploy each policy at the temperature its card records."""

import json
import shutil

import pytest

from torchrl_wamopd.cli import main
from torchrl_wamopd.releases import Release, released_dir


@pytest.fixture
def cold_release(tmp_path):
    """The packaged PushCube-v1 pair with a card that deploys both models at scale 0."""
    folder = tmp_path / "cold"
    shutil.copytree(released_dir("PushCube-v1"), folder)
    card = json.loads((folder / "card.json").read_text())
    card["deployment"] = {"teacher_noise_scale": 0.0, "student_noise_scale": 0.0}
    (folder / "card.json").write_text(json.dumps(card))
    return folder


def test_release_policies_take_the_card_temperature(cold_release):
    rel = Release.load(cold_release)
    assert rel.noise_scale("teacher") == rel.noise_scale("student") == 0.0
    assert rel.policy("teacher").noise_scale == 0.0 and rel.policy().noise_scale == 0.0
    assert rel.policy(noise_scale=0.6).noise_scale == 0.6  # unless the caller says otherwise
    assert Release.load("PushCube-v1").noise_scale("student") >= 0.0
    with pytest.raises(ValueError, match="role"):
        rel.noise_scale("critic")


@pytest.mark.slow
def test_eval_deploys_at_the_card_temperature(cold_release, tmp_path):
    """`wamopd eval` on the cold card: its released student acts exactly as the packaged
    student at `--noise-scales 0` does, and its teacher differs from the packaged one."""
    common = ["eval", "--task", "PushCube-v1", "--split", "screening", "--first-seed", "100",
              "--seeds", "1", "--banks", "0", "--max-macro-steps", "2"]  # fmt: skip
    packaged = Release.load("PushCube-v1")
    scale = packaged.noise_scale("student")
    extra = ["--noise-scales", "0"] if scale != 0.0 else []
    assert main([*common, *extra, "--out", str(tmp_path / "packaged")]) == 0
    assert main([*common, "--release", str(cold_release), "--out", str(tmp_path / "cold")]) == 0
    (p,) = json.loads((tmp_path / "packaged" / "paired.json").read_text())["units"]
    (c,) = json.loads((tmp_path / "cold" / "paired.json").read_text())["units"]
    at_zero = p["outcomes"]["released@0" if extra else "released"]
    assert c["outcomes"]["released"]["return"] == at_zero["return"]
    if packaged.noise_scale("teacher") != 0.0:
        assert c["outcomes"]["teacher"]["return"] != p["outcomes"]["teacher"]["return"]
