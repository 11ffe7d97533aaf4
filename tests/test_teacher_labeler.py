"""TeacherLabeler: labels are the frozen teacher's outputs for the stored contexts and noise."""

import re

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from torchrl_wamopd.models import WAMConfig
from torchrl_wamopd.modules import LockedNoiseBank, WAMPolicy, WorldActionModel
from torchrl_wamopd.transforms.teacher_labeler import TeacherLabeler

CFG = WAMConfig(
    num_blocks=1,
    width=32,
    num_heads=2,
    history=2,
    chunk=2,
    action_dim=3,
    latent_channels=2,
    latent_size=4,
    proprio_dim=4,
    task_cond_dim=3,
)


def _contexts(n: int, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    td = TensorDict(
        {
            ("history", "latents"): torch.randn(n, 2, 2, 4, 4, generator=g),
            ("history", "actions"): torch.randn(n, 2, 2, 3, generator=g),
            ("history", "mask"): torch.ones(n, 2, dtype=torch.bool),
            "proprio": torch.randn(n, 4, generator=g),
            "task_cond": torch.randn(n, 3, generator=g),
            "scene_seed": torch.arange(n, dtype=torch.int64) // 3,
            "macro_step": torch.arange(n, dtype=torch.int64) % 3,
        },
        [n],
    )
    # a student plan, as WAMPolicy writes it during collection
    student = WorldActionModel(CFG, sampler="consistency")
    WAMPolicy(student, generator=torch.Generator().manual_seed(1))(td)
    return td


@pytest.fixture(scope="module")
def teacher():
    torch.manual_seed(0)
    return WorldActionModel(CFG, sampler="euler", video_steps=3, action_steps=3)


def _expected(teacher, td, mode="coherent", scale=1.0):
    """The teacher run by hand, context by context, on the bank's noise (times ``scale``)."""
    bank = LockedNoiseBank("teacher", 0)
    plans, chunks = [], []
    for i in range(td.shape[0]):
        one = td[i : i + 1].select(*teacher.in_keys).clone()
        seed, idx = int(td["scene_seed"][i]), int(td["macro_step"][i])
        ev = bank.noise(seed=seed, role="teacher_video", chunk_index=idx, shape=(1, 2, 4, 4))
        ea = bank.noise(seed=seed, role="teacher_action", chunk_index=idx, shape=(2, 3))
        with torch.no_grad():
            teacher.plan_video(one, noise=scale * ev[None])
            if mode == "exact_condition":
                one["video_plan"] = td["video_plan"][i : i + 1]
            teacher.act(one, noise=scale * ea[None])
        plans.append(one["video_plan"])
        chunks.append(one["action_chunk"])
    return torch.cat(plans), torch.cat(chunks)


def test_labels_on_extend_are_teacher_outputs_and_stable(teacher):
    td = _contexts(7)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(7), batch_size=3)
    rb.append_transform(TeacherLabeler(teacher, batch_size=3), invert=True)
    rb.extend(td.clone())
    stored = rb.storage[:7]
    plan, chunk = _expected(teacher, td)
    torch.testing.assert_close(stored["teacher", "video_plan"], plan, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(stored["teacher", "action_chunk"], chunk, rtol=1e-5, atol=1e-5)
    # sampling reads the stored labels (the transform's read direction is the identity)
    for _ in range(3):
        sample = rb.sample()
        idx = sample["index"] if "index" in sample.keys() else None
        assert ("teacher", "action_chunk") in sample.keys(True)
        if idx is not None:
            torch.testing.assert_close(sample["teacher", "action_chunk"], chunk[idx])
    # the student's entries are untouched
    torch.testing.assert_close(stored["video_plan"], td["video_plan"])


@pytest.mark.parametrize("scale", [0.5, 0.0])
def test_noise_scale_scales_the_teachers_starting_noise(teacher, scale):
    td = _contexts(6)
    out = TeacherLabeler(teacher, noise_scale=scale, batch_size=4)(td.clone())
    plan, chunk = _expected(teacher, td, scale=scale)
    torch.testing.assert_close(out["teacher", "video_plan"], plan, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(out["teacher", "action_chunk"], chunk, rtol=1e-5, atol=1e-5)
    hot = TeacherLabeler(teacher)(td.clone())["teacher", "action_chunk"]
    assert not torch.allclose(out["teacher", "action_chunk"], hot)
    if scale == 0.0:  # the deterministic solve: the noise bank no longer matters
        other = TeacherLabeler(
            teacher, noise_scale=0.0, noise_bank=LockedNoiseBank("x", 7), batch_size=4
        )
        assert torch.equal(
            other(td.clone())["teacher", "action_chunk"], out["teacher", "action_chunk"]
        )
        shared = TeacherLabeler(teacher, noise="shared", noise_scale=0.0, batch_size=4)(td.clone())
        assert torch.equal(shared["teacher", "action_chunk"], out["teacher", "action_chunk"])
    with pytest.raises(ValueError, match="noise_scale"):
        TeacherLabeler(teacher, noise_scale=-1.0)


def test_exact_condition_uses_the_student_plan(teacher):
    td = _contexts(4)
    coherent = TeacherLabeler(teacher)(td.clone())
    exact = TeacherLabeler(teacher, mode="exact_condition")(td.clone())
    _, chunk = _expected(teacher, td, mode="exact_condition")
    torch.testing.assert_close(exact["teacher", "action_chunk"], chunk, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(exact["teacher", "video_plan"], coherent["teacher", "video_plan"])
    assert not torch.allclose(exact["teacher", "action_chunk"], coherent["teacher", "action_chunk"])


def test_batching_and_postproc_give_the_same_labels(teacher):
    td = _contexts(5)
    a = TeacherLabeler(teacher, batch_size=1)(td.clone())
    b = TeacherLabeler(teacher, batch_size=64)(td.clone())
    torch.testing.assert_close(a["teacher", "action_chunk"], b["teacher", "action_chunk"])
    # a collector batch [envs, time] is labelled the same way
    c = TeacherLabeler(teacher)(td.clone().unsqueeze(0))
    torch.testing.assert_close(c["teacher", "action_chunk"][0], a["teacher", "action_chunk"])


def test_contexts_without_ids_are_hashed(teacher):
    td = _contexts(3).exclude("scene_seed", "macro_step")
    lab = TeacherLabeler(teacher)
    x = lab(td.clone())["teacher", "action_chunk"]
    y = lab(td.clone())["teacher", "action_chunk"]
    torch.testing.assert_close(x, y)
    assert not torch.allclose(x[0], x[1])


def test_existing_labels_are_kept_unless_overwrite(teacher):
    td = _contexts(2)
    td["teacher", "action_chunk"] = torch.zeros(2, 2, 3)
    td["teacher", "video_plan"] = torch.zeros(2, 1, 2, 4, 4)
    assert TeacherLabeler(teacher)(td.clone())["teacher", "action_chunk"].abs().sum() == 0
    relabeled = TeacherLabeler(teacher, overwrite=True)(td.clone())
    assert relabeled["teacher", "action_chunk"].abs().sum() > 0


def test_missing_key_names_it(teacher):
    td = _contexts(2).exclude("proprio")
    with pytest.raises(KeyError, match="proprio"):
        TeacherLabeler(teacher)(td)
    with pytest.raises(KeyError, match="video_plan"):
        TeacherLabeler(teacher, mode="exact_condition")(_contexts(2).exclude("video_plan"))
    with pytest.raises(ValueError, match="mode"):
        TeacherLabeler(teacher, mode="nope")


def test_teacher_is_frozen(teacher):
    before = {k: v.clone() for k, v in teacher.state_dict().items()}
    TeacherLabeler(teacher)(_contexts(3))
    assert all(not p.requires_grad for p in teacher.parameters())
    for k, v in teacher.state_dict().items():
        assert torch.equal(v, before[k])


@pytest.mark.slow
def test_as_env_transform_labels_reset_and_step_observations():
    from torchrl_wamopd.models import FrameAutoencoder
    from torchrl_wamopd.transforms import make_wam_env

    cfg = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=4, action_dim=8,
                    latent_channels=8, latent_size=8, proprio_dim=18, patch_size=4)  # fmt: skip
    torch.manual_seed(0)
    teacher = WorldActionModel(cfg, sampler="euler", video_steps=2, action_steps=2)
    env = make_wam_env("PushCube-v1", codec=FrameAutoencoder(hidden=4).freeze(), config=cfg,
                       max_macro_steps=3)  # fmt: skip
    labeler = TeacherLabeler(teacher)
    env.append_transform(labeler)
    try:
        td = env.reset(seed=5)
        assert td["teacher", "video_plan"].shape == (1, 1, 8, 8, 8)
        assert td["teacher", "action_chunk"].shape == (1, 4, 8)
        # the reset label is the teacher's output for that very context
        ctx = td.exclude(("teacher", "video_plan"), ("teacher", "action_chunk"))
        again = TeacherLabeler(teacher)(ctx.clone())
        torch.testing.assert_close(again["teacher", "action_chunk"], td["teacher", "action_chunk"])
        td["action"] = td["teacher", "action_chunk"]
        out = env.step(td)
        assert out["next", "teacher", "action_chunk"].shape == (1, 4, 8)
        assert ("teacher", "video_plan") in env.observation_spec.keys(True)
    finally:
        env.close()


@pytest.mark.slow
def test_make_wam_env_renders_with_the_codec_camera():
    """The env built for a codec renders with the camera the codec was fitted on."""
    from torchrl_wamopd.models import FrameAutoencoder
    from torchrl_wamopd.transforms import make_wam_env

    cfg = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=4, action_dim=8,
                    latent_channels=8, latent_size=8, proprio_dim=18, patch_size=4)  # fmt: skip
    codec = FrameAutoencoder(hidden=4, camera_fov=1.0).freeze()
    env = make_wam_env("PushCube-v1", codec=codec, config=cfg, max_macro_steps=2)
    try:
        base = env.base_env
        assert base.camera_fov == 1.0
        assert base.unwrapped.scene.sensors[base.camera].config.fov == pytest.approx(1.0)
    finally:
        env.close()
    with pytest.raises(ValueError, match="codec was fitted on frames with camera_fov=1.0"):
        make_wam_env("PushCube-v1", codec=codec, config=cfg, camera_fov=0.8)


def test_shared_noise_uses_exactly_the_stored_student_noise(teacher):
    td = _contexts(5)  # WAMPolicy wrote ("noise", "video") / ("noise", "action")
    lab = TeacherLabeler(teacher, noise="shared", batch_size=2)
    out = lab(td.clone())
    plans, chunks = [], []
    for i in range(5):
        one = td[i : i + 1].select(*teacher.in_keys).clone()
        with torch.no_grad():
            teacher.plan_video(one, noise=td["noise", "video"][i : i + 1])
            teacher.act(one, noise=td["noise", "action"][i : i + 1])
        plans.append(one["video_plan"])
        chunks.append(one["action_chunk"])
    torch.testing.assert_close(out["teacher", "video_plan"], torch.cat(plans), rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(
        out["teacher", "action_chunk"], torch.cat(chunks), rtol=1e-5, atol=1e-5
    )
    # the student's noise is left as it was, and independent noise gives other labels
    torch.testing.assert_close(out["noise", "action"], td["noise", "action"])
    indep = TeacherLabeler(teacher)(td.clone())
    assert not torch.allclose(indep["teacher", "action_chunk"], out["teacher", "action_chunk"])
    # new noise for the same contexts changes the shared label (the noise is really read)
    other = td.clone()
    other["noise", "action"] = torch.randn_like(other["noise", "action"])
    again = lab(other)
    assert not torch.allclose(again["teacher", "action_chunk"], out["teacher", "action_chunk"])
    torch.testing.assert_close(again["teacher", "video_plan"], out["teacher", "video_plan"])


def test_shared_noise_needs_the_stored_noise(teacher):
    td = _contexts(2).exclude(("noise", "action"))
    with pytest.raises(KeyError, match=r"noise.*action.*reads the noise the student consumed"):
        TeacherLabeler(teacher, noise="shared")(td)


def test_constructor_arguments_are_validated(teacher):
    with pytest.raises(ValueError, match="noise must be one of"):
        TeacherLabeler(teacher, noise="paired")
    with pytest.raises(ValueError, match="noise_bank would be unused"):
        TeacherLabeler(teacher, noise="shared", noise_bank=LockedNoiseBank("t", 0))
    with pytest.raises(TypeError, match="noise_bank must have a noise"):
        TeacherLabeler(teacher, noise_bank=object())
    with pytest.raises(ValueError, match="batch_size"):
        TeacherLabeler(teacher, batch_size=0)
    with pytest.raises(ValueError, match="video_steps"):
        TeacherLabeler(teacher, video_steps=0)
    with pytest.raises(TypeError, match="WorldActionModel"):
        TeacherLabeler(torch.nn.Linear(2, 2))


@pytest.mark.parametrize(
    "key, bad, expected",
    [
        (("history", "latents"), torch.zeros(3, 2, 2, 4, 5), (3, 2, 2, 4, 4)),
        (("history", "actions"), torch.zeros(3, 2, 3), (3, 2, 2, 3)),
        ("proprio", torch.zeros(3, 5), (3, 4)),
        (("noise", "action"), torch.zeros(3, 2, 4), (3, 2, 3)),
    ],
)
def test_wrong_shapes_name_key_expected_and_got(teacher, key, bad, expected):
    td = _contexts(3)
    td.set(key, bad)
    want = f"{re.escape(repr(key))} must have shape .* = {re.escape(str(expected))} .* got {re.escape(str(tuple(bad.shape)))}"
    with pytest.raises(ValueError, match=want):
        TeacherLabeler(teacher, noise="shared")(td)
