"""Motion-planner demonstrations: generated, replayed into env format, reloaded."""

import json
import pickle
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchrl_wamopd.envs import ManiSkillEnv
from torchrl_wamopd.envs.demos import generate_demos, load_demos, read_demo_metadata

H = 8


@pytest.fixture(scope="module")
def pick_demos(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos") / "pick"
    # (a narrower camera than PickCube's own: demos record it and replay with it)
    rb = generate_demos(
        "PickCube-v1",
        2,
        out_dir=out,
        action_chunk=H,
        image_size=32,
        camera_fov=1.0,
        progress=False,
    )
    return out, rb


@pytest.mark.slow
def test_pickcube_demos_format(pick_demos):
    out, rb = pick_demos
    data = rb[:]
    meta = read_demo_metadata(out)
    assert meta["num_transitions"] == len(rb) == data.shape[0]
    assert meta["replay_successes"] == 2 and meta["planner_failures"] == 0
    # Longer than the 50-step default limit: handled with max_steps.
    assert all(steps > 40 for steps in meta["control_steps"])
    assert data["pixels"].shape[1:] == (32, 32, 3) and data["pixels"].dtype == torch.uint8
    assert data["next", "pixels"].shape[1:] == (32, 32, 3)
    assert data["action"].shape[1:] == (H, 8)
    assert data["action_mask"].shape[1:] == (H,)
    assert data["proprio"].shape[1:] == (18,)
    for key in ("episode", "macro_step", "scene_seed"):
        assert data[key].dtype == torch.int64
    assert data["episode"].unique().tolist() == [0, 1]
    for ep in (0, 1):
        sel = data[data["episode"] == ep]
        assert sel["macro_step"].tolist() == list(range(sel.shape[0]))
        assert sel["next", "info", "success"][-1].item()  # success at the end
        assert sel["next", "done"][-1].item() and not sel["next", "done"][:-1].any()
        assert sel["scene_seed"].unique().numel() == 1
    assert meta["scene_seeds"] == [0, 1]
    assert meta["camera_fov"] == 1.0


@pytest.mark.slow
def test_pickcube_demos_replay_in_env(pick_demos):
    """Stored actions replay to success through a fresh env with the stored seed."""
    out, rb = pick_demos
    episode = rb[:][rb[:]["episode"] == 1]
    env = ManiSkillEnv(
        "PickCube-v1",
        obs_mode="rgb",
        image_size=32,
        camera_fov=read_demo_metadata(out)["camera_fov"],
        action_chunk=H,
        relative_actions=True,
        max_episode_steps=400,
    )
    td = env.reset(seed=int(episode["scene_seed"][0]))
    assert torch.equal(td["pixels"][0], episode["pixels"][0])
    for k in range(episode.shape[0]):
        td = env.step(td.set("action", episode["action"][k : k + 1]))
        td = td["next"]
    assert td["info", "success"].item()
    assert torch.equal(td["pixels"][0], episode["next", "pixels"][-1])
    env.close()


@pytest.mark.slow
def test_demos_reload_in_new_process(pick_demos):
    out, rb = pick_demos
    code = (
        "import sys; from torchrl_wamopd.envs.demos import load_demos; "
        "rb = load_demos(sys.argv[1]); d = rb[:]; "
        "print(len(rb), int(d['pixels'].long().sum()), int(d['episode'].max()))"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code, str(out)], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    data = rb[:]
    expected = f"{len(rb)} {int(data['pixels'].long().sum())} 1"
    assert proc.stdout.strip().splitlines()[-1] == expected


@pytest.mark.slow
@pytest.mark.parametrize("task", ["PushCube-v1", "StackCube-v1", "PlaceSphere-v1"])
def test_other_tasks_demos(task, tmp_path):
    rb = generate_demos(task, 1, out_dir=tmp_path / "d", image_size=16, progress=False)
    data = rb[:]
    assert data["next", "info", "success"][-1].item()
    progress = data["next", "info", "progress"].reshape(-1)
    # the registry's progress: the object ends much nearer its goal than it started
    assert progress[-1].item() > 0.4 and progress[0].item() < 0.2
    meta = json.loads((tmp_path / "d" / "demos.json").read_text())
    assert meta["task"] == task and meta["replay_successes"] == 1


@pytest.mark.parametrize(
    "task, max_steps",
    [
        pytest.param("DrawTriangle-v1", 400, marks=pytest.mark.slow),
        pytest.param("DrawSVG-v1", 600, marks=pytest.mark.slow),
    ],
)
def test_drawing_tasks_demos(task, max_steps, tmp_path):
    """The stick planner (broken in ManiSkill 3.0.1) plans; progress = outline drawn."""
    rb = generate_demos(
        task, 1, out_dir=tmp_path / "d", image_size=16, progress=False, max_steps=max_steps
    )
    data = rb[:]
    # panda_stick: 7 arm joints and no gripper
    assert data["action"].shape[-2:] == (H, 7) and data["proprio"].shape[-1] == 14
    assert data["next", "info", "success"][-1].item()
    progress = data["next", "info", "progress"].reshape(-1)
    assert progress[0].item() < 0.2 and progress[-1].item() == 1.0
    assert bool((progress[1:] >= progress[:-1]).all())  # covered points stay covered
    meta = json.loads((tmp_path / "d" / "demos.json").read_text())
    assert meta["planner_failures"] == 0 and meta["max_steps"] == max_steps


def test_failed_plans_are_counted_not_stored(tmp_path):
    # A 30-step limit is shorter than every plan: both seeds fail, nothing is stored.
    with pytest.raises(ValueError, match=r"only 0/1 successful demos in 2 scene seeds \(2 planner"):
        generate_demos(
            "PushCube-v1",
            1,
            out_dir=tmp_path / "d",
            image_size=16,
            progress=False,
            max_steps=30,
            max_attempts=2,
        )
    assert not (tmp_path / "d" / "demos.json").exists()


def test_load_errors(tmp_path):
    with pytest.raises(ValueError, match=str(tmp_path / "missing")):
        load_demos(tmp_path / "missing")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "demos.json").write_text("{not json")
    with pytest.raises(ValueError, match="corrupt demonstration metadata"):
        load_demos(bad)
    (bad / "demos.json").write_text(json.dumps({"num_transitions": 3}))
    with pytest.raises(ValueError, match=f"corrupt demonstration buffer at {bad}"):
        load_demos(bad)
    with pytest.raises(ValueError, match="no motion planner registered for task 'PokeCube-v1'"):
        generate_demos("PokeCube-v1", 1, out_dir=tmp_path / "x")  # registered, with no planner


class _Boom:
    """Unpickling this writes a marker file: proof that a pickle was executed."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (Path.write_text, (Path(self.marker), "pickle executed"))


def test_load_demos_reads_no_pickle(tmp_path):
    from tensordict import TensorDict
    from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer

    out = tmp_path / "d"
    data = TensorDict(
        {"pixels": torch.arange(3 * 12, dtype=torch.uint8).view(3, 2, 2, 3),
         "episode": torch.tensor([0, 0, 1])},
        batch_size=[3],
    )  # fmt: skip
    rb = TensorDictReplayBuffer(storage=LazyMemmapStorage(3, scratch_dir=out / "storage"))
    rb.extend(data)
    rb.dumps(out)
    (out / "demos.json").write_text(json.dumps({"num_transitions": 3}))
    marker = tmp_path / "marker"
    with open(out / "prefetch.pkl", "wb") as f:  # a hostile folder: TorchRL's loads runs this
        pickle.dump(_Boom(str(marker)), f)
    loaded = load_demos(out)
    assert not marker.exists()
    assert len(loaded) == 3
    assert torch.equal(loaded[:]["pixels"], data["pixels"])
    (out / "demos.json").write_text(json.dumps({"num_transitions": 4}))
    with pytest.raises(ValueError, match="3,\\) stored transitions, demos.json says 4"):
        load_demos(out)
