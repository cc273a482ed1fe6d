"""Config presets and checks, the LiDAR raster, the BEV encoder and its pre-training heads."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from bevdriver.config import PAPER, TINY, BEVDriverConfig, EncoderConfig
from bevdriver.encoder import BEVEncoder, rasterize_lidar
from bevdriver.pretrain_heads import PretrainHeads, light_index, pretrain_loss, temporal_contrastive_loss


def test_config_from_dict_overrides_and_rejects():
    cfg = BEVDriverConfig.from_dict({"encoder": {"image_hw": [120, 160]}, "llm": {"lora_r": 8}, "history": 20})
    assert cfg.encoder.image_hw == (120, 160) and cfg.llm.lora_r == 8 and cfg.history == 20
    assert cfg.qformer == TINY.qformer
    with pytest.raises(ValueError, match="qformer.layerz"):
        BEVDriverConfig.from_dict({"qformer": {"layerz": 3}})
    with pytest.raises(ValueError, match="llm.lora_r"):
        BEVDriverConfig.from_dict({"llm": {"lora_r": "16"}})
    with pytest.raises(ValueError, match="encoder.bev_grid"):
        BEVDriverConfig.from_dict({"encoder": {"bev_grid": 3}})
    assert BEVDriverConfig.from_dict(TINY.to_dict()) == TINY
    assert BEVDriverConfig.from_dict({}, preset="paper") == PAPER


def test_paper_preset_is_the_papers():
    assert (PAPER.encoder.image_backbone, PAPER.encoder.d_model, PAPER.encoder.layers) == ("resnet50", 256, 6)
    q = PAPER.qformer
    assert (q.queries, q.hidden, q.layers, q.heads, q.cross_every) == (32, 768, 12, 12, 2)
    llm = PAPER.llm
    assert (llm.hidden, llm.layers, llm.intermediate, llm.vocab_size) == (4096, 32, 11008, 32000)
    assert (llm.lora_r, llm.lora_alpha, llm.lora_dropout, llm.lora_targets) == (16, 32, 0.05, ("q_proj", "v_proj"))


def test_rasterize_lidar_cells_channels_and_padding():
    cfg = TINY.encoder  # 0.5 m cells, x in [-12, 28), y in [-20, 20): 80 x 80
    pts = torch.tensor([[[27.9, 19.9, 0.1, 0.5],  # farthest ahead, farthest left, ground
                         [-11.9, -19.9, 1.0, 0.9],  # farthest behind, farthest right, obstacle
                         [0.0, 0.0, 0.0, 0.0],  # padding
                         [30.0, 0.0, 1.0, 1.0],  # out of range
                         [5.0, 0.0, 6.0, 1.0]]])  # above lidar_max_z_m
    r = rasterize_lidar(pts, cfg)
    assert r.shape == (1, 3, 80, 80)
    assert torch.allclose(r[0, :, 0, 0], torch.tensor([0.2, 0.0, 0.5]))
    assert torch.allclose(r[0, :, 79, 79], torch.tensor([0.0, 0.2, 0.9]))
    assert float(r.sum()) == pytest.approx(1.8)
    many = torch.tensor([[[1.0, 1.0, 1.0, 0.3]] * 12])  # saturates at 5 points
    assert float(rasterize_lidar(many, cfg)[0, 1].max()) == 1.0


def test_encoder_shapes_and_pretrain_heads():
    enc = BEVEncoder(TINY.encoder)
    heads = PretrainHeads(TINY.encoder, TINY.pretrain, enc.front_channels)
    rgb = torch.randint(0, 256, (2, 4, 3, 120, 160), dtype=torch.uint8)
    lidar = torch.randn(2, 512, 4) * 10
    tokens, aux = enc(rgb, lidar, return_aux=True)
    assert tokens.shape == (2, TINY.encoder.n_tokens, 128) == (2, 27, 128)
    out = heads(tokens, aux)
    assert out["detection"].shape == (2, 20, 20, 7) and out["light_logits"].shape == (2, 4)
    assert out["seg_logits"].shape == (2, 23, 12, 16) and out["embedding"].shape == (2, 64)
    light = torch.tensor([light_index("red"), light_index("off")])
    targets = {"detection": torch.zeros(2, 20, 20, 7), "light": light,
               "seg": torch.randint(0, 23, (2, 120, 160)), "episode": torch.tensor([0, 0]), "frame": torch.tensor([0, 3])}
    targets["detection"][0, 3, 4] = torch.tensor([1.0, 0.1, -0.2, 0.3, 4.5, 1.8, 5.0])
    total, parts = pretrain_loss(out, targets, TINY.pretrain)
    assert set(parts) == {"detection", "segmentation", "contrastive", "light"} and torch.isfinite(total)
    total.backward()
    assert enc.image.conv1.weight.grad is not None and enc.queries.grad.abs().sum() > 0
    no_light = TINY.pretrain.__class__(use_light_loss=False)
    assert "light" not in pretrain_loss(out, targets, no_light)[1]


def test_detection_tokens_decode_their_own_block():
    heads = PretrainHeads(TINY.encoder, TINY.pretrain, 32).eval()  # G = 5: each token owns 4 x 4 cells
    tokens = torch.randn(1, 27, 128)
    base = heads.detection(tokens[:, :25])
    moved = tokens.clone()
    moved[0, 1] += 1.0  # token (row 0, column 1)
    aux = {"front_s8": torch.randn(1, 32, 12, 16), "front_tokens": torch.randn(1, 128, 3, 4)}
    changed = (heads(moved, aux)["detection"] - heads(tokens, aux)["detection"]).abs().sum(-1)[0] > 0  # (20, 20)
    assert changed[0:4, 4:8].all() and changed.sum() == 16
    assert base.shape == (1, 25, 16 * 7)


def test_temporal_contrastive_prefers_near_frames_close():
    episode, frame = torch.tensor([0, 0, 0, 1]), torch.tensor([0, 5, 80, 0])
    a, b = torch.tensor([1.0, 0.0]), torch.tensor([0.0, 1.0])
    good = torch.stack([a, a, b, b])  # frames 0 and 5 alike, the far frame and the other episode apart
    bad = torch.stack([a, b, a, a])
    assert temporal_contrastive_loss(good, episode, frame) < temporal_contrastive_loss(bad, episode, frame)
    assert float(temporal_contrastive_loss(good, torch.tensor([0, 1, 2, 3]), frame)) == 0.0  # no positives


def test_per_image_normalisation_takes_out_a_weathers_brightness_and_contrast():
    from bevdriver.encoder import normalize_images

    g = torch.Generator().manual_seed(0)
    img = torch.randint(60, 160, (2, 3, 24, 32), generator=g).float()  # (N, 3, H, W)
    dim = (img * 0.5 + 20).round().to(torch.uint8)  # darker, flatter: a dusk or fog
    a, b = normalize_images(img.to(torch.uint8), (24, 32), "per_image"), normalize_images(dim, (24, 32), "per_image")
    assert a.shape == (2, 3, 24, 32) and (a - b).abs().max() < 0.05  # the same up to rounding
    assert (normalize_images(img.to(torch.uint8), (24, 32)) - normalize_images(dim, (24, 32))).abs().max() > 1.0
    flat = normalize_images(torch.full((1, 3, 8, 8), 7, dtype=torch.uint8), (8, 8), "per_image")
    assert torch.isfinite(flat).all() and flat.abs().max() == 0
    assert TINY.encoder.image_norm == "per_image" and PAPER.encoder.image_norm == "imagenet"
    with pytest.raises(ValueError, match="image_norm"):
        EncoderConfig(image_norm="hdr")


def test_road_layout_target_and_head():
    import dataclasses

    from bevdriver.data import ROAD_CLASSES, road_grid
    from sumo_scenarios.sensors.semantic import ROAD, ROAD_LINE, SIDEWALK, VEHICLE

    bev = torch.zeros(160, 160, dtype=torch.uint8)  # the default rig: 0.25 m, 28 m ahead, 20 m each side
    bev[:, 76:84] = ROAD  # a 2 m road straight ahead, centred on the ego
    bev[:, 79] = ROAD_LINE  # its centre marking
    bev[:, 84:92] = SIDEWALK  # a sidewalk right of it
    bev[60:64, 72:76] = VEHICLE  # a car on the road's left edge
    grid = road_grid(bev)
    assert grid.shape == (20, 20) and grid.dtype == torch.int64
    assert ROAD_CLASSES[grid[5, 9]] == "road_line" and ROAD_CLASSES[grid[5, 10]] == "road"  # cols 9/10: y 1..0 / 0..-1
    assert ROAD_CLASSES[grid[5, 11]] == "sidewalk" and ROAD_CLASSES[grid[5, 0]] == "other"
    assert ROAD_CLASSES[grid[5, 8]] == "road"  # the car stands on it: road underneath
    with pytest.raises(ValueError, match="detection area"):
        road_grid(torch.zeros(60, 60, dtype=torch.uint8))  # 0.67 m pixels: no whole cell

    enc = BEVEncoder(TINY.encoder)
    heads = PretrainHeads(TINY.encoder, TINY.pretrain, enc.front_channels)
    tokens, aux = enc(torch.randint(0, 256, (1, 4, 3, 120, 160), dtype=torch.uint8), torch.randn(1, 256, 4), return_aux=True)
    tokens = torch.zeros_like(tokens).requires_grad_(True)
    out = heads(tokens, aux)
    assert out["road_logits"].shape == (1, 4, 20, 20)
    out["road_logits"][0, :, 5, 13].sum().backward()  # cell (5, 13) lies in token (1, 3) of the 5 x 5 grid
    assert (tokens.grad[0].abs().sum(-1) > 0).nonzero().flatten().tolist() == [1 * 5 + 3]
    targets = {"detection": torch.zeros(1, 20, 20, 7), "light": torch.tensor([3]), "road": grid[None],
               "seg": torch.zeros(1, 120, 160, dtype=torch.long), "episode": torch.tensor([0]), "frame": torch.tensor([0])}
    assert "road" not in pretrain_loss(heads(tokens, aux), targets, TINY.pretrain)[1]  # the paper's four by default
    with_road = dataclasses.replace(TINY.pretrain, w_road=0.5)
    total, parts = pretrain_loss(heads(tokens, aux), targets, with_road)
    assert parts["road"] > 0 and torch.isfinite(total)


def test_the_lane_head_reads_every_bev_token_and_its_loss_weighs_the_heading():
    import dataclasses

    enc = BEVEncoder(TINY.encoder)
    cfg = dataclasses.replace(TINY.pretrain, w_lane=1.0)
    assert PretrainHeads(TINY.encoder, TINY.pretrain, enc.front_channels).lane is None  # off by default: not built
    heads = PretrainHeads(TINY.encoder, cfg, enc.front_channels)
    tokens, aux = enc(torch.randint(0, 256, (2, 4, 3, 120, 160), dtype=torch.uint8), torch.randn(2, 256, 4), return_aux=True)
    tokens = tokens.detach().requires_grad_(True)
    out = heads(tokens, aux)
    assert out["lane"].shape == (2, 2)
    out["lane"][0].sum().backward()
    g = TINY.encoder.bev_grid
    assert (tokens.grad[0, :g * g].abs().sum(-1) > 0).all()  # every BEV token, not the global ones
    assert (tokens.grad[0, g * g:].abs().sum() == 0) and (tokens.grad[1].abs().sum() == 0)
    targets = {"detection": torch.zeros(2, 20, 20, 7), "light": torch.tensor([3, 3]), "road": torch.zeros(2, 20, 20),
               "seg": torch.zeros(2, 120, 160, dtype=torch.long), "episode": torch.tensor([0, 0]),
               "frame": torch.tensor([0, 30])}
    fixed = {k: v.detach() for k, v in heads(tokens, aux).items()}
    assert "lane" not in pretrain_loss(fixed, {**targets, "lane": fixed["lane"]}, TINY.pretrain)[1]  # off by default
    assert pretrain_loss(fixed, {**targets, "lane": fixed["lane"]}, cfg)[1]["lane"] == 0.0
    off = fixed["lane"] + torch.tensor([0.2, 0.0])  # 0.2 m of offset wrong
    turned = fixed["lane"] + torch.tensor([0.0, 0.04])  # 0.04 rad of heading wrong: 0.2 m at the default scale
    a = pretrain_loss(fixed, {**targets, "lane": off}, cfg)[1]["lane"]
    b = pretrain_loss(fixed, {**targets, "lane": turned}, cfg)[1]["lane"]
    assert a == pytest.approx(0.1, abs=1e-5) and b == pytest.approx(0.1, abs=1e-5)  # mean of the two columns


def test_the_detection_loss_is_balanced_so_nothing_anywhere_is_no_minimum():
    """InterFuser's balanced L1: with 2 of 400 cells occupied, predicting "nothing" costs 0.5 (a plain mean
    over the cells would charge 0.005 and keep it there); fitted freely, the grid finds both objects."""
    from bevdriver.pretrain_heads import detection_loss

    target = torch.zeros(1, 20, 20, 7)
    target[0, 5, 10, 0] = target[0, 12, 3, 0] = 1.0
    nothing = torch.zeros(1, 20, 20, 7)
    assert float(detection_loss(nothing, target)) == pytest.approx(0.5)
    assert float(detection_loss(target.clone(), target)) == pytest.approx(0.0)

    def fitted(loss_fn) -> torch.Tensor:  # (20, 20) occupied cells after 30 SGD steps on a free grid
        logits = torch.full((1, 20, 20, 7), -3.0, requires_grad=True)
        opt = torch.optim.SGD([logits], lr=50.0)
        for _ in range(30):
            pred = torch.cat([torch.sigmoid(logits[..., :1]), logits[..., 1:]], dim=-1)
            opt.zero_grad()
            loss_fn(pred, target).backward()
            opt.step()
        return torch.sigmoid(logits[0, ..., 0].detach()) > 0.5

    occ = fitted(detection_loss)
    assert occ[5, 10] and occ[12, 3] and int(occ.sum()) == 2

    def plain_mean(pred, target):  # the loss before 2026-12-16: one mean over all 400 cells
        return (pred[..., 0] - target[..., 0]).abs().mean()

    assert int(fitted(plain_mean).sum()) == 0  # it finds neither


def test_the_calibrated_detection_loss_gives_p_occupied_where_the_balanced_one_fires():
    """One cell occupied in 1 of 10 look-alike frames (the same prediction for all): the balanced L1's
    minimum says "occupied" (above the occupied cells' share), BCE's is P(occupied) = 0.1."""
    from bevdriver.pretrain_heads import detection_loss

    target = torch.zeros(10, 20, 20, 7)
    target[0, 5, 10, 0] = 1.0

    def fitted(calibrated: bool) -> float:  # P(occupied) of cell (5, 10) after fitting one shared free grid
        logits = torch.zeros(1, 20, 20, 7, requires_grad=True)
        opt = torch.optim.Adam([logits], lr=0.1)
        for _ in range(300):
            pred = torch.cat([torch.sigmoid(logits[..., :1]), logits[..., 1:]], dim=-1).expand(10, -1, -1, -1)
            opt.zero_grad()
            detection_loss(pred, target, calibrated=calibrated).backward()
            opt.step()
        return float(torch.sigmoid(logits[0, 5, 10, 0]))

    assert fitted(calibrated=True) == pytest.approx(0.1, abs=0.02)
    assert fitted(calibrated=False) > 0.9


def test_lidar_tokens_come_from_the_stage_of_the_stride_asked_for():
    # tiny's 80 x 80 raster: 3 x 3 LiDAR tokens at stride 32 (both presets'), 5 x 5 at 16, 10 x 10 at 8
    assert TINY.encoder.lidar_stride == 32 and PAPER.encoder.lidar_stride == 32
    rgb = torch.zeros(1, 4, 3, 96, 128, dtype=torch.uint8)
    pts = torch.tensor([[[20.0, 15.0, 1.0, 0.9], [20.0, -15.0, 1.0, 0.9]]])  # two posts far ahead, left and right
    for stride, grid, stages in ((32, (3, 3), 4), (16, (5, 5), 3), (8, (10, 10), 2)):
        enc = BEVEncoder(dataclasses.replace(TINY.encoder, lidar_stride=stride)).eval()
        assert enc.lidar_grid == grid and enc.lidar_pos.shape[1] == grid[0] * grid[1]
        names = {n.split(".")[0] for n, _ in enc.lidar.named_parameters() if n.startswith("layer")}
        assert names == {f"layer{i}" for i in range(1, stages + 1)}  # nothing built that no token reads
        feats = enc.lidar.features(rasterize_lidar(pts, enc.cfg))
        assert len(feats) == stages and tuple(feats[-1].shape[-2:]) == grid
        assert enc(rgb, pts).shape == (1, 27, 128)
    with pytest.raises(ValueError, match="encoder.lidar_stride"):
        BEVDriverConfig.from_dict({"encoder": {"lidar_stride": 4}})
