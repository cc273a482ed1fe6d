"""BEVDriver end to end: shapes, trainable sets, an overfit, determinism, step() == forward()."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from bevdriver.config import TINY
from bevdriver.model import BEVDriver, parameter_counts

TEXT = "At the next traffic light, please turn left."


@pytest.fixture(scope="module")
def model() -> BEVDriver:
    return BEVDriver(TINY)


def _clip(b: int, t: int, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    return {"rgb": torch.randint(0, 256, (b, t, 4, 3, 120, 160), dtype=torch.uint8, generator=g),
            "lidar": torch.randn(b, t, 256, 4, generator=g) * 10,
            "speed": torch.rand(b, t, generator=g) * 8}


def test_forward_shapes_and_padding(model):
    model.eval()
    c = _clip(2, 3)
    mask = torch.tensor([[True, True, True], [True, True, False]])
    with torch.no_grad():
        out = model(c["rgb"], c["lidar"], c["speed"], [TEXT, "Turn right."], mask)
        short = model(c["rgb"][1:, :2], c["lidar"][1:, :2], c["speed"][1:, :2], ["Turn right."])
    assert out["waypoints"].shape == (2, 3, 5, 2) and out["completion_logits"].shape == (2, 3, 2)
    # a padded clip's real frames do not depend on the padding or on the other clip (left-padded text)
    assert torch.allclose(out["waypoints"][1, :2], short["waypoints"][0], atol=1e-4)
    with torch.no_grad():  # from cached (float16) BEV tokens, as a frozen-encoder training loop does
        bev = model.encoder(c["rgb"].flatten(0, 1), c["lidar"].flatten(0, 1)).view(2, 3, 27, 128).half()
        cached = model.forward_bev(bev, c["speed"], [TEXT, "Turn right."], mask)
    assert torch.allclose(cached["waypoints"][mask], out["waypoints"][mask], atol=1e-3)
    loss, parts = model.loss(out, torch.randn(2, 5, 2), torch.tensor([[0, 0, 1], [0, 1, 0]]), mask)
    assert torch.isfinite(loss) and set(parts) == {"waypoints_l1", "completion_ce"}
    per_frame, _ = model.loss(out, torch.randn(2, 3, 5, 2), torch.zeros(2, 3, dtype=torch.long), mask)
    assert torch.isfinite(per_frame)
    counts = parameter_counts(model)
    assert counts["total"] == sum(v for k, v in counts.items() if k not in ("total", "llm_lora"))


def test_trainable_sets(model):
    model.set_trainable(encoder=False, qformer=False, llm="lora", heads=True)
    names = [n for n, p in model.named_parameters() if p.requires_grad]
    assert names and all("lora_" in n or n.startswith(("waypoint_head.", "completion_head.")) for n in names)
    assert any("lora_" in n for n in names)
    model.train()
    assert not model.encoder.training and not model.qformer.training  # frozen parts stay in eval mode
    assert model.llm.training and model.waypoint_head.training
    model.set_trainable()  # stage 2: frozen encoder
    assert not any(p.requires_grad for p in model.encoder.parameters())
    assert all(p.requires_grad for p in model.qformer.parameters())
    model.set_trainable(encoder=True)  # stage 3: end to end
    assert all(p.requires_grad for p in model.encoder.parameters())
    model.set_trainable()
    model.eval()


@pytest.mark.slow
def test_loss_falls_on_a_tiny_batch():
    model = BEVDriver(dataclasses.replace(TINY, seed=1))
    model.set_trainable(encoder=False, qformer=False, llm="lora", heads=True)
    model.train()
    torch.manual_seed(0)  # LoRA dropout draws from the global generator
    c = _clip(2, 2, seed=1)
    target = torch.tensor([[[1.5, 0.0], [3.0, 0.2], [4.5, 0.5], [6.0, 1.0], [7.5, 1.8]],
                           [[1.0, 0.0], [2.0, -0.3], [3.0, -0.8], [3.5, -1.5], [4.0, -2.5]]])
    done = torch.tensor([[0, 1], [0, 0]])
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=3e-3)
    losses = []
    for _ in range(30):
        out = model(c["rgb"], c["lidar"], c["speed"], [TEXT, "Turn right."])
        loss, _ = model.loss(out, target, done)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.3 * losses[0]


def test_same_seed_same_model_and_output(model):
    torch.manual_seed(1234)  # the outer RNG state does not matter
    twin = BEVDriver(TINY).eval()
    model.eval()
    c = _clip(1, 2, seed=2)
    with torch.no_grad():
        a = model(c["rgb"], c["lidar"], c["speed"], [TEXT])
        b = twin(c["rgb"], c["lidar"], c["speed"], [TEXT])
    assert torch.equal(a["waypoints"], b["waypoints"]) and torch.equal(a["completion_logits"],
                                                                       b["completion_logits"])


def _steps(model, c, text, frames):
    outs = []
    for k in frames:
        cams = c["rgb"][0, k].permute(0, 2, 3, 1).numpy()  # (4, H, W, 3)
        outs.append(model.step(cams, c["lidar"][0, k].numpy(), float(c["speed"][0, k]), text))
    return outs


def test_step_matches_full_clip_forward(model):
    c = _clip(1, 4, seed=3)
    model.new_episode()
    with torch.no_grad():
        full = model(c["rgb"], c["lidar"], c["speed"], [TEXT])
    outs = _steps(model, c, TEXT, range(4))
    for k, o in enumerate(outs):
        wp, p_done, p_brake = o.waypoints, o.p_done, o.p_brake
        assert p_brake is None and o.perception is None  # no brake flag, no safety heads in the preset
        assert wp.shape == (5, 2) and wp.dtype == np.float32
        np.testing.assert_allclose(wp, full["waypoints"][0, k].numpy(), atol=1e-4)
        assert p_done == pytest.approx(float(torch.softmax(full["completion_logits"][0, k], -1)[1]), abs=1e-5)
    # a dict of cameras (Observation.cameras) works as well
    names = ("front", "left", "right", "rear")
    model.new_episode()
    wp = model.step({n: c["rgb"][0, 0, i].permute(1, 2, 0).numpy() for i, n in enumerate(names)},
                       c["lidar"][0, 0].numpy(), float(c["speed"][0, 0]), TEXT).waypoints
    np.testing.assert_allclose(wp, full["waypoints"][0, 0].numpy(), atol=1e-4)


def test_history_window_and_instruction_change(model):
    c = _clip(1, 4, seed=4)
    model.cfg = dataclasses.replace(TINY, history=2)
    try:
        model.new_episode()
        wp = _steps(model, c, TEXT, range(4))[-1].waypoints
        with torch.no_grad():
            window = model(c["rgb"][:, 2:], c["lidar"][:, 2:], c["speed"][:, 2:], [TEXT])
        np.testing.assert_allclose(wp, window["waypoints"][0, -1].numpy(), atol=1e-4)
        model.cfg = dataclasses.replace(TINY, on_new_instruction="requery")
        model.new_episode()
        _steps(model, c, TEXT, range(3))
        wp_new = _steps(model, c, "Turn right.", [3])[0].waypoints
        with torch.no_grad():
            requeried = model(c["rgb"], c["lidar"], c["speed"], ["Turn right."])
        np.testing.assert_allclose(wp_new, requeried["waypoints"][0, -1].numpy(), atol=1e-4)
    finally:
        model.cfg = TINY
    model.new_episode()  # reset (the default): a new instruction starts a new history
    _steps(model, c, TEXT, range(3))
    wp_reset = _steps(model, c, "Turn right.", [3])[0].waypoints
    with torch.no_grad():
        alone = model(c["rgb"][:, 3:], c["lidar"][:, 3:], c["speed"][:, 3:], ["Turn right."])
    np.testing.assert_allclose(wp_reset, alone["waypoints"][0, 0].numpy(), atol=1e-4)


def test_l2_squares_only_the_coordinate_asked_for(model):
    pred = torch.zeros(1, 2, 5, 2)  # (B, T, K, 2)
    target = torch.zeros(1, 2, 5, 2)
    target[..., 0], target[..., 1] = 2.0, -3.0  # 2 m forward error, 3 m lateral error on every waypoint
    out = {"waypoints": pred, "completion_logits": torch.zeros(1, 2, 2)}
    done = torch.zeros(1, 2, dtype=torch.long)
    l1, parts = model.loss(out, target, done)
    l2, parts2 = model.loss(out, target, done, lateral="l2")
    ce = 0.2 * float(torch.log(torch.tensor(2.0)))  # CE of equal logits, weighted
    assert parts["waypoints_l1"] == pytest.approx((2 + 3) / 2) and float(l1) == pytest.approx(2.5 + ce, rel=1e-5)
    assert parts2["waypoints_l1"] == pytest.approx((2 + 9) / 2) and float(l2) == pytest.approx(5.5 + ce, rel=1e-5)
    _, both = model.loss(out, target, done, lateral="l2", longitudinal="l2")
    _, lon = model.loss(out, target, done, longitudinal="l2")
    assert both["waypoints_l1"] == pytest.approx((4 + 9) / 2) and lon["waypoints_l1"] == pytest.approx((4 + 3) / 2)


def test_speed_prior_head_starts_at_constant_speed_and_learns_the_change():
    from bevdriver.heads import WaypointGRU

    torch.manual_seed(0)
    head = WaypointGRU(16, hidden=8, waypoints=5, speed_prior=True)
    feat, speed = torch.randn(3, 16), torch.tensor([0.0, 4.0, 10.0])
    wp = head(feat, speed)  # (3, 5, 2)
    expected = torch.stack([speed[:, None] * 0.5 * torch.arange(1, 6), torch.zeros(3, 5)], -1)
    assert torch.allclose(wp, expected)  # untrained: driving on at the current speed, straight
    target = expected.clone()
    target[:, :, 1] = 0.3 * torch.arange(1, 6)  # drifting left
    opt = torch.optim.Adam(head.parameters(), lr=1e-2)
    first = None
    for _ in range(60):
        loss = (head(feat, speed) - target).abs().mean()
        first = first if first is not None else float(loss)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(loss) < 0.3 * first
    plain = WaypointGRU(16, hidden=8, waypoints=5)
    assert not plain.speed_prior and not torch.allclose(plain(feat, speed), expected)


def test_a_head_without_the_speed_input_never_sees_the_speed():
    from bevdriver.config import HeadsConfig
    from bevdriver.heads import WaypointGRU

    torch.manual_seed(0)
    blind = WaypointGRU(16, hidden=8, waypoints=5, speed_input=False)
    feat = torch.randn(3, 16)
    assert torch.equal(blind(feat, torch.tensor([0.0, 4.0, 10.0])), blind(feat, torch.zeros(3)))
    seeing = WaypointGRU(16, hidden=8, waypoints=5)
    assert not torch.equal(seeing(feat, torch.tensor([0.0, 4.0, 10.0])), seeing(feat, torch.zeros(3)))
    with pytest.raises(ValueError, match="speed_input"):
        WaypointGRU(16, speed_prior=True, speed_input=False)
    with pytest.raises(ValueError, match="speed_input"):
        blind.use_speed_prior()
    with pytest.raises(ValueError, match="speed_input"):
        HeadsConfig(speed_prior=True, speed_input=False)


def test_the_brake_flag_head_is_optional_seeded_and_trained_by_its_own_term():
    plain = BEVDriver(TINY)
    assert plain.brake_head is None and "brake_head" not in parameter_counts(plain)
    cfg = dataclasses.replace(TINY, heads=dataclasses.replace(TINY.heads, brake=True, w_brake=0.5))
    built = BEVDriver(cfg)
    plain.add_brake_head()  # added to a model built without it (train.build): the same parameters
    for a, b in zip(built.brake_head.parameters(), plain.brake_head.parameters()):
        assert torch.equal(a, b)
    assert parameter_counts(built)["brake_head"] > 0
    c = _clip(2, 3, seed=4)
    built.train()
    out = built(c["rgb"], c["lidar"], c["speed"], [TEXT, TEXT])
    assert out["brake_logits"].shape == (2, 3, 2)  # (B, T, 2) one flag per frame
    wp, done = torch.zeros(2, 3, 5, 2), torch.zeros(2, 3, dtype=torch.long)
    brake = torch.tensor([[0, 1, 1], [0, 0, 1]])
    without, parts0 = built.loss(out, wp, done)
    total, parts = built.loss(out, wp, done, brake=brake)
    expect = torch.nn.functional.cross_entropy(out["brake_logits"].flatten(0, 1), brake.flatten())
    assert "brake_ce" not in parts0 and parts["brake_ce"] == pytest.approx(expect.item(), rel=1e-5)
    assert total.item() == pytest.approx(without.item() + 0.5 * expect.item(), rel=1e-5)
    built.new_episode()
    with torch.no_grad():
        full = built(c["rgb"][:1], c["lidar"][:1], c["speed"][:1], [TEXT])
    outs = _steps(built, c, TEXT, range(3))
    for k, o in enumerate(outs):  # step() gives the same P(brake) as the clip forward
        assert o.p_brake == pytest.approx(float(torch.softmax(full["brake_logits"][0, k], -1)[1]), abs=1e-5)


def test_fitting_the_flag_alone_survives_a_batch_with_nothing_scored():
    cfg = dataclasses.replace(TINY, heads=dataclasses.replace(TINY.heads, brake=True))
    model = BEVDriver(cfg).set_trainable(qformer=False, llm="frozen", heads=False, brake=True)
    c = _clip(1, 2, seed=5)
    out = model(c["rgb"], c["lidar"], c["speed"], [TEXT])
    standing = torch.full((1, 2), -100)  # every frame standing: no brake target
    total, parts = model.loss(out, torch.zeros(1, 2, 5, 2), torch.zeros(1, 2, dtype=torch.long), brake=standing)
    total.backward()  # only the flag trains: the loss still has a graph
    assert "brake_ce" not in parts and all(p.grad is not None for p in model.brake_head.parameters())


def test_merged_lora_steps_to_the_adapters_waypoints():
    """The committed checkpoint with its LoRA adapters folded into the LLM (the agent's merge_lora option)
    answers a 20-step drive with the waypoints of the adapters, to float rounding."""
    import copy

    from bevdriver.agent import DEFAULT_CHECKPOINT
    from bevdriver.checkpoint import load_checkpoint

    base, _meta = load_checkpoint(DEFAULT_CHECKPOINT)
    merged = copy.deepcopy(base)
    assert merged.merge_lora() and not hasattr(merged.llm, "merge_and_unload")
    assert not merged.merge_lora()  # nothing left to merge
    rng = np.random.default_rng(0)
    h, w = base.cfg.encoder.image_hw
    for m in (base, merged):
        m.new_episode()
    for k in range(20):
        cams = rng.integers(0, 255, (4, h, w, 3), dtype=np.uint8)
        lidar = np.concatenate([rng.uniform(-30, 30, (3000, 2)), rng.uniform(-2, 2, (3000, 1)),
                                rng.uniform(0, 1, (3000, 1))], axis=1).astype(np.float32)
        text = "Turn left at the next junction." if k < 12 else "Follow this road."
        a, b = base.step(cams, lidar, 3.0, text), merged.step(cams, lidar, 3.0, text)
        np.testing.assert_allclose(b.waypoints, a.waypoints, atol=1e-3)
        assert abs(a.p_done - b.p_done) < 1e-3
