"""Losses against hand computations; gradient scope; key renaming; errors."""

import math

import pytest
import torch
from tensordict import TensorDict

from torchrl_wamopd.models import WAMConfig
from torchrl_wamopd.modules import WorldActionModel, apply_joint_lora, lora_parameters
from torchrl_wamopd.objectives import (
    OPDLoss,
    WAMConsistencyLoss,
    WAMFlowMatchingLoss,
    gradient_interaction,
)

CFG = WAMConfig(
    num_blocks=1, width=32, num_heads=2, history=2, chunk=2, action_dim=3,
    latent_channels=2, latent_size=4, proprio_dim=4, task_cond_dim=3,
)  # fmt: skip
B = 3


def data(seed=0):
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.randn(*s, generator=g)  # noqa: E731
    return TensorDict(
        {
            ("history", "latents"): r(B, 2, 2, 4, 4),
            ("history", "actions"): r(B, 2, 2, 3),
            ("history", "mask"): torch.tensor([[False, True], [True, True], [True, True]]),
            "proprio": r(B, 4),
            "task_cond": r(B, 3),
            ("teacher", "video_plan"): r(B, 1, 2, 4, 4),
            ("teacher", "action_chunk"): r(B, 2, 3),
            ("target", "video_plan"): r(B, 1, 2, 4, 4),
            ("target", "action_chunk"): r(B, 2, 3),
            ("noise", "video"): r(B, 1, 2, 4, 4),
            ("noise", "action"): r(B, 2, 3),
            ("noise", "flow"): r(B, 2, 3),
        },
        [B],
    )


def net_ctx(model, td):
    """The network inputs, normalised by hand."""
    return dict(
        hist_latents=torch.where(
            td["history", "mask"][..., None, None, None], td["history", "latents"], 0.0
        ),
        hist_actions=torch.where(
            td["history", "mask"][..., None, None],
            (td["history", "actions"] - model.action_mean) / model.action_std,
            0.0,
        ),
        hist_mask=td["history", "mask"],
        proprio=(td["proprio"] - model.proprio_mean) / model.proprio_std,
        task_cond=td["task_cond"],
    )


def student_model(seed=0):
    torch.manual_seed(seed)
    m = WorldActionModel(CFG, sampler="consistency")
    m.set_normalization(
        action_mean=torch.tensor([0.1, -0.2, 0.3]), action_std=torch.tensor([2.0, 0.5, 1.0])
    )
    return m


def rho(e, d):
    return d * d * (torch.sqrt(1 + (e / d) ** 2) - 1)


@pytest.mark.parametrize("penalty", ["pseudo_huber", "huber", "l2"])
def test_opd_loss_equals_hand_computation(penalty):
    model, td = student_model(), data()
    delta = 0.5
    out = OPDLoss(model, delta=delta, penalty=penalty)(td)
    net, c = model.network, net_ctx(model, td)
    ones = torch.ones(B)
    with torch.no_grad():
        ev, ea, ef = td["noise", "video"], td["noise", "action"], td["noise", "flow"]
        c_skip, c_out = 0.25 / (1 + 0.25), 0.5 / math.sqrt(1 + 0.25)
        z_s = c_skip * ev - c_out * net.video_velocity(**c, x_video=ev, sigma=ones)
        a_s = ea - net.action_velocity(**c, plan=z_s, x_action=ea, sigma=ones)
        a_t = (td["teacher", "action_chunk"] - model.action_mean) / model.action_std
        v_f = net.action_velocity(**c, plan=z_s, x_action=ef, sigma=ones)

        def pen(e):
            if penalty == "pseudo_huber":
                return rho(e, delta)
            if penalty == "huber":
                return torch.where(e.abs() <= delta, 0.5 * e**2, delta * (e.abs() - 0.5 * delta))
            return e**2

        exp_video = pen(z_s - td["teacher", "video_plan"]).mean()
        exp_action = pen(a_s - a_t).mean()
        exp_flow = 0.2 * ((v_f - (ef - a_t)) ** 2).mean()
    assert torch.allclose(out["loss_video"], exp_video, atol=1e-5)
    assert torch.allclose(out["loss_action"], exp_action, atol=1e-5)
    assert torch.allclose(out["loss_flow"], exp_flow, atol=1e-5)
    assert not out["action_error"].requires_grad


def test_opd_masks_and_action_only():
    model, td = student_model(), data()
    td["collector", "mask"] = torch.tensor([True, True, False])
    td["action_mask"] = torch.tensor([True, False]).expand(B, 2).clone()
    full = OPDLoss(model, reduction="none", penalty="l2")(td)
    out = OPDLoss(model, penalty="l2")(td)
    # per-sample 'none' values are already masked means; padded sample 2 is excluded
    assert torch.allclose(out["loss_video"], full["loss_video"][:2].mean(), atol=1e-6)
    assert torch.allclose(out["loss_action"], full["loss_action"][:2].mean(), atol=1e-6)
    td2 = td.clone()
    td2["teacher", "action_chunk"][:, 1] += 100.0  # the masked action step does not matter
    td2["teacher", "video_plan"][2] += 100.0  # nor the padded sample
    out2 = OPDLoss(model, penalty="l2")(td2)
    assert torch.allclose(out2["loss_action"], out["loss_action"]) and torch.allclose(
        out2["loss_video"], out["loss_video"]
    )
    ablation = OPDLoss(model, action_only=True)(td)
    assert ablation["loss_video"].item() == 0.0 and ablation["video_error"] > 0


def test_opd_gradients_reach_only_lora_and_interaction():
    model = apply_joint_lora(student_model(), rank=2)
    with torch.no_grad():
        for n, p in model.named_parameters():
            if "lora_B" in n:
                p.normal_(0, 0.05)
    before = {n: p.detach().clone() for n, p in model.named_parameters()}
    loss = OPDLoss(model)
    out = loss(data())
    cos = gradient_interaction(out, lora_parameters(model))
    # the same cosine computed here from the two losses' gradients
    params = [q[1] if isinstance(q, tuple) else q for q in lora_parameters(model)]

    def flat(key):
        grads = torch.autograd.grad(out[key], params, retain_graph=True, allow_unused=True)
        return torch.cat(
            [
                (g if g is not None else torch.zeros_like(q)).reshape(-1)
                for g, q in zip(grads, params)
            ]
        )

    expected = torch.nn.functional.cosine_similarity(flat("loss_video"), flat("loss_action"), dim=0)
    assert torch.isclose(cos, expected, atol=1e-5), (cos, expected)
    sum(v for k, v in out.items() if k.startswith("loss_")).backward()
    for n, p in model.named_parameters():
        if "lora_" in n:
            assert p.grad is not None
        else:
            assert p.grad is None, n
    assert all(torch.equal(before[n], p) for n, p in model.named_parameters())
    # the action loss alone reaches the LoRA weights, and not through the plan
    out = loss(data())
    g = torch.autograd.grad(
        out["loss_action"], [p for _, p in lora_parameters(model)], allow_unused=True
    )
    assert any(x is not None and x.abs().sum() > 0 for x in g)


def test_set_keys_renames_every_read_key_and_missing_label_errors():
    model, td = student_model(), data()
    loss = OPDLoss(model)
    ref = loss(td)
    renamed = TensorDict({}, [B])
    mapping = {}
    for field in loss._AcceptedKeys.__dataclass_fields__:
        key = getattr(loss.tensor_keys, field)
        if td.get(key, None) is not None:
            new = ("renamed", field)
            renamed.set(new, td.get(key))
            mapping[field] = new
    loss.set_keys(**mapping)
    out = loss(renamed)
    assert torch.allclose(out["loss_action"], ref["loss_action"]) and torch.allclose(
        out["loss_video"], ref["loss_video"]
    )
    loss.set_keys(teacher_action=None)
    with pytest.raises(KeyError, match="teacher.*action_chunk"):
        loss(renamed)
    with pytest.raises(KeyError, match="teacher"):
        OPDLoss(model)(td.exclude(("teacher", "video_plan")))


def test_flow_matching_loss_equals_hand_computation():
    torch.manual_seed(0)
    model = WorldActionModel(CFG)
    td = data()
    g = torch.Generator().manual_seed(3)
    td["fm"] = TensorDict(
        {
            "sigma_video": torch.rand(B, generator=g),
            "sigma_action": torch.rand(B, generator=g),
            "noise_video": torch.randn(B, 1, 2, 4, 4, generator=g),
            "noise_action": torch.randn(B, 2, 3, generator=g),
        },
        [B],
    )
    out = WAMFlowMatchingLoss(model, video_coeff=2.0)(td)
    net, c = model.network, net_ctx(model, td)
    sv, sa = td["fm", "sigma_video"], td["fm", "sigma_action"]
    x0v, ev = td["target", "video_plan"], td["fm", "noise_video"]
    x0a, ea = td["target", "action_chunk"], td["fm", "noise_action"]
    with torch.no_grad():
        xv = (1 - sv.view(B, 1, 1, 1, 1)) * x0v + sv.view(B, 1, 1, 1, 1) * ev
        exp_v = ((net.video_velocity(**c, x_video=xv, sigma=sv) - (ev - x0v)) ** 2).mean()
        xa = (1 - sa.view(B, 1, 1)) * x0a + sa.view(B, 1, 1) * ea
        exp_a = (
            (net.action_velocity(**c, plan=x0v, x_action=xa, sigma=sa) - (ea - x0a)) ** 2
        ).mean()
    assert torch.allclose(out["loss_video_fm"], 2 * exp_v, atol=1e-5)
    assert torch.allclose(out["loss_action_fm"], exp_a, atol=1e-5)
    # randomness from a generator is reproducible
    td2 = data().exclude("fm")
    l1 = WAMFlowMatchingLoss(model, generator=torch.Generator().manual_seed(0))(td2)
    l2 = WAMFlowMatchingLoss(model, generator=torch.Generator().manual_seed(0))(td2)
    assert torch.equal(l1["loss_video_fm"], l2["loss_video_fm"])


def test_consistency_loss_hand_computation_soft_update_and_frozen_teacher():
    from torchrl.objectives import SoftUpdate

    torch.manual_seed(0)
    teacher = WorldActionModel(CFG, video_steps=4, action_steps=4)
    student = WorldActionModel(CFG, sampler="consistency")
    student.load_state_dict(teacher.state_dict())
    loss = WAMConsistencyLoss(student, teacher, delta=0.5)
    updater = SoftUpdate(loss, eps=0.5)
    td = data()
    td["cd"] = TensorDict(
        {
            "noise_video": torch.randn(B, 1, 2, 4, 4),
            "noise_action": torch.randn(B, 2, 3),
            "index_video": torch.tensor([0, 1, 3]),
            "index_action": torch.tensor([2, 0, 3]),
        },
        [B],
    )
    out = loss(td)
    net, c = student.network, net_ctx(student, td)
    with torch.no_grad():
        grid_v = torch.tensor([5 * s / (1 + 4 * s) for s in (1.0, 0.75, 0.5, 0.25, 0.0)])
        grid_a = torch.tensor([1.0, 0.75, 0.5, 0.25, 0.0])
        nv, na = td["cd", "index_video"], td["cd", "index_action"]
        sv, sv1 = grid_v[nv].view(B, 1, 1, 1, 1), grid_v[nv + 1].view(B, 1, 1, 1, 1)
        x0v, ev = td["target", "video_plan"], td["cd", "noise_video"]
        xv = (1 - sv) * x0v + sv * ev
        xv1 = xv + (sv1 - sv) * net.video_velocity(**c, x_video=xv, sigma=sv.flatten())

        def fv(x, s):
            c_skip, c_out = 0.25 / (s**2 + 0.25), s * 0.5 / torch.sqrt(s**2 + 0.25)
            return c_skip * x - c_out * net.video_velocity(**c, x_video=x, sigma=s.flatten())

        exp_v = rho(fv(xv, sv) - fv(xv1, sv1), 0.5).mean()
        sa, sa1 = grid_a[na].view(B, 1, 1), grid_a[na + 1].view(B, 1, 1)
        x0a = (td["target", "action_chunk"] - student.action_mean) / student.action_std
        ea = td["cd", "noise_action"]
        xa = (1 - sa) * x0a + sa * ea
        va = net.action_velocity(**c, plan=x0v, x_action=xa, sigma=sa.flatten())
        xa1 = xa + (sa1 - sa) * va
        fa1 = xa1 - sa1 * net.action_velocity(**c, plan=x0v, x_action=xa1, sigma=sa1.flatten())
        exp_a = rho((xa - sa * va) - fa1, 0.5).mean()
        exp_fm = 0.1 * ((va - (ea - x0a)) ** 2).mean()
    assert torch.allclose(out["loss_video_cd"], exp_v, atol=1e-5)
    assert torch.allclose(out["loss_action_cd"], exp_a, atol=1e-5)
    assert torch.allclose(out["loss_action_fm"], exp_fm, atol=1e-5)
    t_before = {n: p.clone() for n, p in teacher.state_dict().items()}
    opt = torch.optim.Adam([p for p in student.parameters() if p.requires_grad], lr=1e-2)
    sum(v for k, v in out.items() if k.startswith("loss_")).backward()
    opt.step()
    updater.step()
    target = loss.target_student_network_params
    live = loss.student_network_params
    name = ("network", "action_head", "1", "weight")
    assert not torch.equal(target[name], live[name])  # EMA lags the student
    assert all(torch.equal(t_before[n], p) for n, p in teacher.state_dict().items())
    with pytest.raises(ValueError, match="consistency"):
        WAMConsistencyLoss(teacher, teacher)


def _three_losses():
    torch.manual_seed(0)
    teacher = WorldActionModel(CFG, video_steps=2, action_steps=2)
    student = WorldActionModel(CFG, sampler="consistency")
    student.load_state_dict(teacher.state_dict())
    return {
        "opd": OPDLoss(student_model()),
        "fm": WAMFlowMatchingLoss(teacher),
        "cd": WAMConsistencyLoss(student, teacher),
    }


@pytest.mark.parametrize("name", ["opd", "fm", "cd"])
def test_in_keys_are_derived_and_out_keys_are_what_forward_writes(name):
    loss = _three_losses()[name]
    td = data()
    assert set(loss.in_keys) <= set(td.keys(include_nested=True, leaves_only=True))
    # in_keys follow a rename, and holds only required keys: dropping one breaks forward
    required = loss.in_keys[-1]
    loss.set_keys(**{f: ("moved", f) for f in loss._AcceptedKeys.__dataclass_fields__
                     if getattr(loss.tensor_keys, f) == required})  # fmt: skip
    assert required not in loss.in_keys and any(k[0] == "moved" for k in loss.in_keys)
    loss.set_keys(**{f: None for f in loss._AcceptedKeys.__dataclass_fields__})
    assert set(loss(td).keys()) == set(loss.out_keys)
    with pytest.raises(KeyError):
        loss(td.exclude(required))
    # a model without proprio / task_cond does not ask for them
    bare = WAMConfig(**{**CFG.__dict__, "proprio_dim": 0, "task_cond_dim": 0})
    keys = OPDLoss(WorldActionModel(bare, sampler="consistency")).in_keys
    assert "proprio" not in keys and "task_cond" not in keys


@pytest.mark.parametrize("name", ["opd", "fm", "cd"])
def test_coefficients_are_schedulable_buffers(name):
    loss = _three_losses()[name]
    td = data()
    term = {"opd": "loss_action", "fm": "loss_action_fm", "cd": "loss_action_cd"}[name]
    gen = lambda: torch.Generator().manual_seed(0)  # noqa: E731
    loss.generator = gen()
    before = loss(td)[term]
    buf = loss.action_coeff
    loss.action_coeff = 0.5  # a float assignment copies into the registered buffer
    assert loss.action_coeff is buf and float(buf) == 0.5
    assert "action_coeff" in dict(loss.named_buffers())
    loss.generator = gen()
    assert torch.allclose(loss(td)[term], 0.5 * before)
