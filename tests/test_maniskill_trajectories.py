"""ManiSkill trajectory files (``RecordEpisode``'s ``.h5`` + ``.json``) in and out, on the real simulator.

The file under test is recorded by ManiSkill's own ``RecordEpisode`` wrapper around
ManiSkill's PushCube-v1 motion planner (three successful episodes) and a seeded
random-action episode (a failure). The reader replays it into the project's demos and
reports fidelity; the writer's file is read back with ManiSkill's own utilities and
replayed by ManiSkill's ``replay_trajectory``; ``wamopd release --demos FILE.h5`` turns
the recorded file into a card; bad files are refused naming the file.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
import shutil
import sys

import numpy as np
import pytest
import torch

from torchrl_wamopd.envs.trajectory_demos import export_maniskill_demos, import_maniskill_demos
from torchrl_wamopd.envs.trajectory_files import (
    TrajectoryFileError,
    json_path_of,
    read_trajectory_file,
)

TASK = "PushCube-v1"
PLANNED = (0, 1, 2)  # scene seeds the motion planner solves
RANDOM_SEED = 5  # the random-action episode


def _record(folder, name: str = "push"):
    """Record the episodes through ManiSkill's RecordEpisode (as its own planner scripts do)."""
    import gymnasium as gym
    import mani_skill.envs  # noqa: F401
    from mani_skill.examples.motionplanning.panda import solutions
    from mani_skill.utils.wrappers import RecordEpisode

    env = gym.make(TASK, obs_mode="none", control_mode="pd_joint_pos", render_backend="none",
                   sim_backend="physx_cpu", max_episode_steps=400)  # fmt: skip
    env = RecordEpisode(env, str(folder), trajectory_name=name, save_video=False,
                        source_type="motionplanning")  # fmt: skip
    for seed in PLANNED:
        with contextlib.redirect_stdout(io.StringIO()):
            res = solutions.solvePushCube(env, seed=seed, debug=False, vis=False)
        assert not isinstance(res, int) and bool(res[-1]["success"]), f"planner failed on {seed}"
    env.reset(seed=RANDOM_SEED)
    rng, space = np.random.default_rng(0), env.action_space
    for _ in range(10):
        env.step(rng.uniform(space.low, space.high).astype(np.float32))
    env.close()
    return folder / f"{name}.h5"


def _copy(src, dst_h5, edit=None):
    """A copy of a trajectory pair, its ``.json`` passed through ``edit``."""
    shutil.copy(src, dst_h5)
    data = json.loads(json_path_of(src).read_text())
    if edit is not None:
        edit(data)
    json_path_of(dst_h5).write_text(json.dumps(data))
    return dst_h5


def _absolute(demos):
    """Demo macro-steps' absolute joint targets ``[N, H, 8]`` (arm deltas + chunk-start joints)."""
    absolute = demos["action"].clone()
    absolute[..., :7] += demos["proprio"][:, None, :7]
    return absolute


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    return _record(tmp_path_factory.mktemp("recorded"))


@pytest.fixture(scope="module")
def tampered(recorded, tmp_path_factory):
    """The recorded pair with episode 2's reset seed changed: its scene is not the file's."""

    def reseed(data):
        data["episodes"][2]["reset_kwargs"]["seed"] = data["episodes"][2]["episode_seed"] = 3

    return _copy(recorded, tmp_path_factory.mktemp("tampered") / "push.h5", reseed)


@pytest.fixture(scope="module")
def imported(tampered, tmp_path_factory):
    out = tmp_path_factory.mktemp("imported") / "demos"
    rb = import_maniskill_demos(tampered, out_dir=out, task=TASK, image_size=16, progress=False)
    return out, rb


def test_recorded_file_is_the_layout_maniskill_documents(recorded):
    from mani_skill.utils.io_utils import load_json

    data = load_json(str(json_path_of(recorded)))
    assert data["env_info"]["env_id"] == TASK
    tfile = read_trajectory_file(recorded, task=TASK, control_mode="pd_joint_pos")
    assert [e.seed for e in tfile.episodes] == [*PLANNED, RANDOM_SEED]
    assert [e.success for e in tfile.episodes] == [True, True, True, False]
    assert tfile.action_dim == 8 and tfile.source_type == "motionplanning"
    ep = tfile.episodes[0]
    assert tfile.actions(ep).shape == (ep.elapsed_steps, 8)
    assert tfile.env_states(ep)["actors"]["cube"].shape == (ep.elapsed_steps + 1, 13)


def test_reader_replays_reproducing_episodes_and_reports_the_others(imported, tampered):
    out, rb = imported
    meta = json.loads((out / "demos.json").read_text())
    src = meta["source"]
    assert meta["task"] == TASK and meta["demo_file"] == str(tampered)
    assert meta["num_episodes"] == 2 and meta["scene_seeds"] == [0, 1]
    assert src["episodes_in_file"] == 4 and src["reproduced"] == 2
    assert src["not_reproduced"] == [2] and src["unsuccessful_in_file"] == 1
    by_id = {r["episode_id"]: r for r in src["episodes"]}
    assert "differs from the file's env_states[0]" in by_id[2]["reason"]
    assert by_id[2]["initial_state_error"] > 1e-3
    assert by_id[3]["reason"].startswith("unsuccessful in the file") and not by_id[3]["replayed"]
    for i in (0, 1):  # fidelity: same scene, same success, sub-millimetre drift
        r = by_id[i]
        assert r["reason"] is None and r["initial_state_error"] == 0.0
        assert r["replay_success"] is True and r["file_success"] is True
        assert 0.0 <= r["max_position_error_m"] < 5e-3
    assert meta["replay_failures"] == 1

    # the project's demo format: macro-steps of 8 relative targets, rendered frames
    data = rb[:]
    assert data["pixels"].shape[1:] == (16, 16, 3) and data["pixels"].dtype == torch.uint8
    assert data["action"].shape[1:] == (8, 8)
    tfile = read_trajectory_file(tampered)
    for e, seed in enumerate((0, 1)):
        ep = data[data["episode"] == e]
        assert (ep["scene_seed"] == seed).all() and bool(ep["next", "info", "success"][-1])
        assert ep["macro_step"].tolist() == list(range(ep.shape[0]))
        # arm deltas + the joints at each chunk start are the file's absolute targets
        absolute = _absolute(ep).reshape(-1, 8)[ep["action_mask"].reshape(-1)]
        want = torch.from_numpy(tfile.actions(tfile.episodes[e]))
        n = min(len(absolute), len(want))
        assert n >= len(want) - 8  # (the env stops at success, inside the last chunk)
        torch.testing.assert_close(absolute[:n], want[:n], atol=1e-5, rtol=0)


def test_writer_output_loads_and_replays_with_maniskill_and_reads_back(imported, tmp_path, capsys):
    from mani_skill.trajectory import replay_trajectory
    from mani_skill.utils.io_utils import load_json

    folder, rb = imported
    path = tmp_path / "export" / "push.h5"
    summary = export_maniskill_demos(folder, path, progress=False)
    assert summary["episodes"] == 2 and summary["success_mismatches"] == []
    with pytest.raises(FileExistsError):
        export_maniskill_demos(folder, path, progress=False)
    assert not list(path.parent.glob(".*.tmp*")), "temporary files left behind"

    # ManiSkill's own utilities read it
    import h5py

    data = load_json(str(json_path_of(path)))
    assert data["env_info"]["env_id"] == TASK
    assert [e["episode_seed"] for e in data["episodes"]] == [0, 1]
    assert all(e["control_mode"] == "pd_joint_pos" and e["success"] for e in data["episodes"])
    with h5py.File(path, "r") as f:
        assert sorted(f) == ["traj_0", "traj_1"]
        for e, steps in zip(data["episodes"], summary["control_steps"]):
            g = f[f"traj_{e['episode_id']}"]
            assert g["actions"].shape == (steps, 8) == (e["elapsed_steps"], 8)
            assert g["env_states"]["actors"]["cube"].shape[0] == steps + 1
            assert bool(g["success"][-1]) and g["obs"].shape[0] == steps + 1
    # ... and ManiSkill's replay tool reproduces every episode from it
    capsys.readouterr()
    replay_trajectory.main(replay_trajectory.parse_args(["--traj-path", str(path)]))
    assert "Replayed 2 episodes, 2/2=100.00% demos saved" in capsys.readouterr().out

    # writer -> reader: the same demonstrations again
    again = import_maniskill_demos(path, out_dir=tmp_path / "again", image_size=16, progress=False)
    a, b = rb[:], again[:]
    meta = json.loads((tmp_path / "again" / "demos.json").read_text())
    assert meta["scene_seeds"] == [0, 1] and meta["source"]["not_reproduced"] == []
    assert a.shape == b.shape and torch.equal(a["episode"], b["episode"])
    # the absolute targets are the same; the deltas drift as the replays do (contacts
    # amplify float rounding: well under a millimetre of cube, ~1e-2 rad of joint here)
    # (the file holds the steps the env ran: a target after the success that ended the
    # episode inside its last chunk is not in it, so the read-back pads that chunk there)
    mask = b["action_mask"]
    assert (a["action_mask"] | ~mask).all() and mask[:, :-1].all()
    torch.testing.assert_close(_absolute(b)[mask], _absolute(a)[mask], atol=1e-5, rtol=0)
    torch.testing.assert_close(b["action"][mask], a["action"][mask], atol=5e-2, rtol=0)
    assert max(r["max_position_error_m"] for r in meta["source"]["episodes"]) < 5e-3
    assert bool(b["next", "info", "success"][-1])


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_release_from_a_maniskill_trajectory_file_writes_a_card(recorded, tmp_path):
    from test_release_quickstart import TINY

    from torchrl_wamopd.cli import main
    from torchrl_wamopd.envs.trajectory_files import file_sha256
    from torchrl_wamopd.trainers.release import ReleaseConfig

    config = tmp_path / "release.json"
    config.write_text(json.dumps(ReleaseConfig(**TINY).to_dict()))
    out = tmp_path / "rel"
    argv = ["release", "--config", str(config), "--demos", str(recorded), "--out", str(out)]
    assert main(argv) == 0
    card = json.loads((out / "card.json").read_text())
    src = card["data"]["demo_source"]
    assert card["release_config"]["demos"]["demo_file"] == str(recorded)
    assert card["data"]["demos"] == 2 and card["data"]["demo_scene_seeds"] == [0, 1]
    assert src["type"] == "maniskill_trajectory" and src["sha256"] == file_sha256(recorded)
    assert src["reproduced"] == 2 and src["not_reproduced"] == []
    assert f"ManiSkill trajectory file `{recorded}`" in (out / "card.md").read_text()
    demos = json.loads((out / "work" / "demos" / "demos.json").read_text())
    assert demos["demo_file"] == str(recorded) and demos["planner_successes"] is None
    for f in ("codec", "teacher", "student", "card.md"):
        assert (out / f).exists(), f


# ---------------------------------------------------------------------- bad files
def _bad_files(recorded, folder):
    """Each broken pair and what its refusal must say."""
    cases = {}
    missing = folder / "nojson.h5"
    shutil.copy(recorded, missing)
    cases["missing json"] = (missing, "no nojson.json beside it")
    cases["wrong env_id"] = (
        _copy(recorded, folder / "pull.h5", lambda d: d["env_info"].update(env_id="PullCube-v1")),
        "recorded in 'PullCube-v1', the config's task is 'PushCube-v1'",
    )

    def ee_mode(d):
        d["episodes"][1]["control_mode"] = "pd_ee_delta_pose"

    cases["wrong control mode"] = (
        _copy(recorded, folder / "ee.h5", ee_mode),
        "episode 1 was recorded in control mode 'pd_ee_delta_pose', the project's env needs "
        "'pd_joint_pos'",
    )
    torn = _copy(recorded, folder / "torn.h5")
    torn.write_bytes(torn.read_bytes()[: torn.stat().st_size // 2])
    cases["torn h5"] = (torn, "torn")
    cases["zero episodes"] = (
        _copy(recorded, folder / "empty.h5", lambda d: d.update(episodes=[])),
        "lists no episodes",
    )

    cases["fewer episodes than num_demos"] = (
        _copy(recorded, folder / "short.h5", lambda d: d.update(episodes=d["episodes"][:1])),
        "short.json lists 1 episodes, 2 are wanted",
    )

    def screening_seed(d):
        d["episodes"][0]["reset_kwargs"]["seed"] = d["episodes"][0]["episode_seed"] = 900_001

    cases["seed in the screening split"] = (
        _copy(recorded, folder / "seed.h5", screening_seed),
        "episode 0 has reset seed 900001, outside [0, 900000)",
    )
    return cases


def test_bad_files_are_refused_before_anything_is_written(recorded, tmp_path):
    from torchrl_wamopd.cli import main

    # (the refusal is the config's resolution, which runs before --print-config prints
    # and before a run writes anything; --print-config keeps a missed refusal from
    # starting a release)
    cases = _bad_files(recorded, tmp_path)
    for what, (path, says) in cases.items():
        out = tmp_path / f"out_{path.stem}"
        argv = ["release", "--demos", str(path), "--out", str(out), "--num-demos", "2"]
        with pytest.raises(TrajectoryFileError) as info:
            main([*argv, "--print-config"])
        msg = str(info.value)
        assert msg.startswith(f"ManiSkill trajectory file {path}: "), (what, msg)
        assert says in msg, (what, msg)
        assert isinstance(info.value, ValueError) and info.value.path == path
        assert not out.exists(), f"{what}: --out written before the refusal"


def test_bad_file_is_one_line_at_the_console(recorded, tmp_path, monkeypatch, capsys):
    from torchrl_wamopd.cli import main

    path, says = _bad_files(recorded, tmp_path)["wrong control mode"]
    monkeypatch.setattr(sys, "argv", ["wamopd", "release", "--demos", str(path), "--out",
                                      str(tmp_path / "o"), "--print-config"])  # fmt: skip
    assert main() == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(
        f"wamopd release: error: ManiSkill trajectory file {path}"
    )
    assert says in err[0]


def test_no_reproducing_episode_is_refused_naming_the_file_and_why(recorded, tmp_path):
    only_failure = _copy(
        recorded, tmp_path / "fail.h5", lambda d: d.update(episodes=d["episodes"][3:])
    )
    with pytest.raises(TrajectoryFileError, match=re.escape(str(only_failure))) as info:
        import_maniskill_demos(only_failure, out_dir=tmp_path / "d", image_size=16, progress=False)
    assert "0 of 1 episodes reproduce" in str(info.value)
    assert "episode 3: unsuccessful in the file" in str(info.value)
    assert not (tmp_path / "d" / "demos.json").exists()


def test_demos_of_a_changed_file_are_refused_not_reused(recorded, tmp_path):
    from torchrl_wamopd.trainers.release import ReleaseConfig, load_demo_data

    cfg = ReleaseConfig(task=TASK, num_demos=1, demo_file=str(recorded))
    folder = tmp_path / "demos"
    folder.mkdir()
    meta = dict(task=TASK, action_chunk=8, image_size=64, camera_fov=None, max_steps=400,
                demo_file=str(recorded), num_episodes=1, source={"sha256": "0" * 64})  # fmt: skip
    (folder / "demos.json").write_text(json.dumps(meta))
    with pytest.raises(TrajectoryFileError, match="changed since its demos at"):
        load_demo_data(cfg, folder)
    planner = dict(meta, demo_file=None)
    (folder / "demos.json").write_text(json.dumps(planner))
    with pytest.raises(ValueError, match="have demo_file=None, config wants"):
        load_demo_data(cfg, folder)
