"""The three training stages on a dataset our recorder writes, resume after a kill, the open-loop
evaluation, and the trained agent driving through the benchmark's process boundary."""

import dataclasses
import json

import pytest
import torch

from bevdriver.checkpoint import load_checkpoint
from bevdriver.evaluate import eval_open_loop
from bevdriver.train import TrainConfig, WindowDataset, train
from langauto.collect import CollectConfig, collect
from langauto.routes import generate

pytestmark = [pytest.mark.sumo, pytest.mark.render, pytest.mark.slow]
SMALL = dict(batch_size=2, history=8, clip_stride=8, lidar_points=1024, warmup_steps=2, log_every=1, threads=1,
             workers=0)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("bev_ds")
    collect(generate("Town01", "tiny", 1, 5), root, CollectConfig(max_frames=100), workers=1, progress=False)
    return root


@pytest.fixture(scope="module")
def encoder_run(data, tmp_path_factory):
    out = tmp_path_factory.mktemp("enc")
    ckpt = train(TrainConfig(stage="encoder", steps=3, save_every=3, **SMALL), data, out, progress=False)
    return out, ckpt


def test_windows_have_per_frame_targets(data):
    ds = WindowDataset(data, 8, 8, 1024)
    item = ds[3]
    assert item["rgb"].shape[:2] == (8, 4) and item["waypoints"].shape == (8, 5, 2)
    assert item["completed"].shape == (8,) and item["valid"].dtype == torch.bool
    assert "[x]" not in item["instruction"] and item["instruction"]


def test_windows_take_the_centreline_target_when_asked(data):
    from langauto import dataset as D

    driven, route = WindowDataset(data, 8, 8, 1024), WindowDataset(data, 8, 8, 1024, waypoint_target="route")
    ep_dir, _clip, end = route.items[3]
    a, b = driven[3], route[3]
    n = int(b["valid"].sum())
    meas = D.read_measurements(D.frame_dir(ep_dir, end))
    assert b["waypoints"][n - 1].tolist() == D.waypoint_targets(meas["route_waypoints"]).tolist()
    assert a["waypoints"][n - 1].tolist() == D.waypoint_targets(meas["future_waypoints"]).tolist()
    assert torch.equal(a["waypoint_valid"], b["waypoint_valid"]) and torch.equal(a["rgb"], b["rgb"])
    with pytest.raises(ValueError, match="waypoint_target"):
        WindowDataset(data, 8, 8, 1024, waypoint_target="lane")


def test_windows_cover_every_frame_an_instruction_was_shown(data):
    ds = WindowDataset(data, 8, 8, 1024)
    for ep_dir, clip, end in ds.items:
        assert clip["start"] <= end <= clip.get("shown_end", clip["end"])
    last = {(ep.name, c["start"]): e for ep, c, e in ds.items}
    assert all(e == c.get("shown_end", c["end"]) for ep, c, _ in ds.items for e in [last[(ep.name, c["start"])]])
    kinds = ds.kinds()
    assert len(kinds) == len(ds) and set(kinds) <= {"end", "brake", "go", "turn", "still", "plain"} and "end" in kinds
    for (ep_dir, clip, end), kind in zip(ds.items, kinds):  # completion windows are exactly the done ends
        assert (kind == "end") == (end == clip["end"] and clip["completed"])


def test_the_sampling_pool_repeats_turns_and_ends_and_thins_standing():
    from bevdriver.train import pool_of

    cfg = TrainConfig(turn_repeat=3, end_repeat=2, still_keep=3)
    kinds = ["plain", "turn", "still", "still", "still", "still", "end"]
    assert pool_of(kinds, cfg) == [0, 1, 1, 1, 2, 5, 6, 6]
    assert pool_of(kinds, TrainConfig(turn_repeat=1, end_repeat=1, still_keep=1)) == list(range(7))
    assert pool_of(["brake", "plain", "brake"], TrainConfig(brake_repeat=2)) == [0, 0, 1, 2, 2]
    assert pool_of(["brake", "plain", "go"], TrainConfig(go_repeat=3)) == [0, 1, 2, 2, 2]
    assert pool_of(["brake", "plain", "go"], TrainConfig()) == [0, 1, 2]  # the paper's: no window kind drawn more


def test_brake_and_go_windows_are_where_the_expert_slows_down_and_drives_off(data):
    from langauto import dataset as D

    ds = WindowDataset(data, 8, 8, 1024)
    kinds = ds.kinds()
    for (ep_dir, clip, end), kind in zip(ds.items, kinds):
        meas = D.read_measurements(D.frame_dir(ep_dir, end))
        slowing = meas["speed"] >= 0.5 and (meas["should_brake"] or meas["target_speed"] < 0.5 * meas["speed"])
        starting = meas["speed"] < 0.5 and meas["target_speed"] >= 1.0
        done = end == clip["end"] and clip["completed"]
        assert (kind == "brake") == (slowing and not done)
        assert (kind == "go") == (starting and not done)


def test_encoder_batches_pair_frames_close_in_time():
    from bevdriver.train import order, paired

    index = [(e, s) for e in range(3) for s in range(200)]  # (episode, step), as FrameDataset.index
    for step in range(20):
        batch = paired(order(len(index), 16, 0, step), index, 10, 0, step)
        assert len(batch) == 16
        for a, b in zip(batch[:8], batch[8:]):  # each of the second half sits near one of the first
            assert index[a][0] == index[b][0] and 1 <= abs(index[a][1] - index[b][1]) <= 10


def test_encoder_stage_logs_and_writes_a_small_checkpoint(encoder_run):
    out, ckpt = encoder_run
    rows = [json.loads(x) for x in (out / "train_log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [1, 2, 3]
    assert all(k in rows[0] for k in ("detection", "segmentation", "light", "contrastive", "samples_per_s"))
    assert (out / "loss.png").exists()
    model, meta = load_checkpoint(ckpt)
    assert meta["trained"]["stage"] == "encoder"
    stored = torch.load(ckpt / "weights.pt", weights_only=True)
    assert stored and all(k.startswith("encoder.") for k in stored)  # nothing else changed: nothing else stored


def test_encoder_stage_with_the_road_layout_loss(data, tmp_path):
    train(TrainConfig(stage="encoder", steps=2, save_every=2, road_weight=0.5, **SMALL), data, tmp_path, progress=False)
    rows = [json.loads(x) for x in (tmp_path / "train_log.jsonl").read_text().splitlines()]
    assert all(r["road"] > 0 for r in rows)


def test_encoder_stage_with_the_lane_loss_from_init_and_without_its_labels(data, encoder_run, tmp_path):
    import shutil

    cfg = TrainConfig(stage="encoder", steps=2, save_every=2, lane_weight=1.0, **SMALL)
    ckpt = train(cfg, data, tmp_path / "a", init=str(encoder_run[1]), progress=False)  # from stage 1's checkpoint
    rows = [json.loads(x) for x in (tmp_path / "a" / "train_log.jsonl").read_text().splitlines()]
    assert all(r["lane"] > 0 for r in rows) and load_checkpoint(ckpt)[0].cfg.pretrain.w_lane == 1.0
    old = tmp_path / "old"  # a collection recorded before format 3: no lane labels
    shutil.copytree(data, old)
    for m in old.glob("*/frames/*/measurements.json"):
        meas = json.loads(m.read_text())
        meas.pop("route_offset_m"), meas.pop("route_heading_rad")
        m.write_text(json.dumps(meas))
    with pytest.raises(ValueError, match="lane_weight: the dataset has no route_offset_m"):
        train(cfg, old, tmp_path / "b", init=str(encoder_run[1]), progress=False)
    off = train(dataclasses.replace(cfg, lane_weight=0.0), old, tmp_path / "c", init=str(ckpt), progress=False)
    assert load_checkpoint(off)[0].cfg.pretrain.w_lane == 0.0  # 0 turns it off, from a checkpoint trained with it too


def test_pipeline_resumes_after_a_kill_to_the_same_weights(data, encoder_run, tmp_path):
    cfg = TrainConfig(stage="pipeline", steps=6, save_every=100, **SMALL)
    whole = train(cfg, data, tmp_path / "a", init=str(encoder_run[1]), progress=False)
    assert train(cfg, data, tmp_path / "b", init=str(encoder_run[1]), progress=False, stop_after=3) is None
    resumed = train(cfg, data, tmp_path / "b", init=str(encoder_run[1]), progress=False)
    a = torch.load(whole / "weights.pt", weights_only=True)
    b = torch.load(resumed / "weights.pt", weights_only=True)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert not any(k.startswith("encoder.") and not torch.equal(a[k], torch.load(
        encoder_run[1] / "weights.pt", weights_only=True)[k]) for k in a if k.startswith("encoder."))  # frozen
    assert load_checkpoint(whole)[0].cfg.history == cfg.history  # the closed loop keeps the trained window
    assert load_checkpoint(whole)[1]["rig"] == "default"  # the rig the test's collection was rendered with
    steps = [json.loads(x)["step"] for x in (tmp_path / "b" / "train_log.jsonl").read_text().splitlines()]
    assert steps == [1, 2, 3, 4, 5, 6]  # no step logged twice
    with pytest.raises(ValueError, match="another configuration"):
        train(dataclasses.replace(cfg, lr=1.0), data, tmp_path / "b", progress=False)
    # a setting stage 2 never reads (stage 1's lane weight: a default changed since the kill) is the same run
    assert train(cfg, data, tmp_path / "c", init=str(encoder_run[1]), progress=False, stop_after=3) is None
    unread = dataclasses.replace(cfg, lane_weight=cfg.lane_weight + 1.0)
    c = torch.load(train(unread, data, tmp_path / "c", init=str(encoder_run[1]), progress=False) / "weights.pt",
                   weights_only=True)
    assert all(torch.equal(a[k], c[k]) for k in a)


def test_a_later_run_reads_an_earlier_runs_feature_cache(data, encoder_run, tmp_path):
    cfg = TrainConfig(stage="pipeline", steps=2, save_every=100, **SMALL)
    first = train(cfg, data, tmp_path / "a", init=str(encoder_run[1]), progress=False)
    cached = sorted((tmp_path / "a" / "features").rglob("*.pt"))
    assert cached  # one file per episode, under the encoder's hash
    stamps = [f.stat().st_mtime_ns for f in cached]
    tuned = dataclasses.replace(cfg, lateral_loss="l2", longitudinal_loss="l2")
    shared = train(tuned, data, tmp_path / "b", init=str(first), progress=False, cache=tmp_path / "a" / "features")
    own = train(tuned, data, tmp_path / "c", init=str(first), progress=False)
    assert not (tmp_path / "b" / "features").exists()
    assert [f.stat().st_mtime_ns for f in cached] == stamps  # read, not written again
    a = torch.load(shared / "weights.pt", weights_only=True)
    b = torch.load(own / "weights.pt", weights_only=True)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    with pytest.raises(ValueError, match="for the pipeline stage"):
        train(TrainConfig(stage="encoder", steps=1, **SMALL), data, tmp_path / "d", cache=tmp_path / "a" / "features")


@pytest.fixture(scope="module")
def student_data(tmp_path_factory):
    """A distillation round: the blind baseline drives, the expert labels every frame."""
    root = tmp_path_factory.mktemp("bev_dagger")
    collect(generate("Town01", "tiny", 1, 6), root, CollectConfig(max_frames=80, student="baseline"), workers=1,
            progress=False)
    return root


def test_a_round_trains_on_the_earlier_data_and_its_own_encoding_only_its_new_episodes(data, student_data,
                                                                                       encoder_run, tmp_path):
    from bevdriver.data import episodes_in
    from langauto import dataset as D

    cfg = TrainConfig(stage="pipeline", steps=2, save_every=100, waypoint_target="plan", **SMALL)
    cache = tmp_path / "features"
    first = train(cfg, data, tmp_path / "r0", init=str(encoder_run[1]), progress=False, cache=cache)
    before = {f: f.stat().st_mtime_ns for f in cache.rglob("*.pt")}
    assert len(before) == len(episodes_in(data))
    both = [data, student_data]
    ckpt = train(cfg, both, tmp_path / "r1", init=str(first), progress=False, cache=cache)
    after = {f: f.stat().st_mtime_ns for f in cache.rglob("*.pt")}
    assert len(after) == len(episodes_in(both)) == len(before) + len(episodes_in(student_data))
    assert all(after[f] == t for f, t in before.items())  # the earlier round's tokens read, not encoded again
    run = json.loads((tmp_path / "r1" / "run.json").read_text())
    assert run["data"] == [str(data.resolve()), str(student_data.resolve())]
    assert load_checkpoint(ckpt)[1]["trained"]["data"] == run["data"]
    windows = WindowDataset(both, 8, 8, 1024, waypoint_target="plan")
    assert {ep.parent for ep, _c, _e in windows.items} == {data, student_data}
    # the student's own path is no target: its driven positions are refused
    with pytest.raises(ValueError, match="driven by a student"):
        WindowDataset(both, 8, 8, 1024, waypoint_target="driven")
    # the centreline target is one: where the student drifts, it points back to the lane's centre
    route = WindowDataset(both, 8, 8, 1024, waypoint_target="route")
    assert set(route.target_of.values()) == {"route"} and route.items == windows.items
    checked, not_the_plan = 0, 0
    for i, (ep_dir, _clip, end) in enumerate(route.items):
        if ep_dir.parent == student_data:
            meas = D.read_measurements(D.frame_dir(ep_dir, end))
            item = route[i]
            last = item["waypoints"][int(item["valid"].sum()) - 1].tolist()
            assert last == D.waypoint_targets(meas["route_waypoints"]).tolist()
            checked += 1
            not_the_plan += last != D.waypoint_targets(meas["plan_waypoints"]).tolist()
    assert checked and not_the_plan  # the student's windows, on the centreline target, not the plan's
    # mixed: the expert's own episodes keep the centreline target, the student's take the expert's plan
    mixed = WindowDataset(both, 8, 8, 1024, waypoint_target="mixed")
    assert mixed.items == windows.items
    told_apart = set()
    for i, (ep_dir, _clip, end) in enumerate(mixed.items):
        field, other = ("plan_waypoints", "route_waypoints") if ep_dir.parent == student_data else \
            ("route_waypoints", "plan_waypoints")
        meas = D.read_measurements(D.frame_dir(ep_dir, end))
        item = mixed[i]
        last = item["waypoints"][int(item["valid"].sum()) - 1].tolist()
        assert last == D.waypoint_targets(meas[field]).tolist()
        if last != D.waypoint_targets(meas[other]).tolist():
            told_apart.add(ep_dir.parent)
    assert told_apart == {data, student_data}  # windows where the two targets differ, in both collections
    with pytest.raises(ValueError, match="named twice"):
        train(cfg, [data, data], tmp_path / "r2", init=str(first), progress=False)
    with pytest.raises(ValueError, match="stage 1"):
        train(TrainConfig(stage="encoder", steps=1, **SMALL), both, tmp_path / "r3", progress=False)


def test_end_to_end_trains_the_encoder_too(data, encoder_run, tmp_path):
    cfg = TrainConfig(stage="end_to_end", steps=2, save_every=100, **SMALL)
    ckpt = train(cfg, data, tmp_path, init=str(encoder_run[1]), progress=False)
    before = torch.load(encoder_run[1] / "weights.pt", weights_only=True)
    after = torch.load(ckpt / "weights.pt", weights_only=True)
    assert any(not torch.equal(before[k], after[k]) for k in before)


def test_pipeline_keeps_the_speed_prior_and_the_speed_cap_in_the_checkpoint(data, encoder_run, tmp_path):
    cfg = TrainConfig(stage="pipeline", steps=2, save_every=100, waypoint_prior="speed", max_speed_mps=4.0, **SMALL)
    ckpt = train(cfg, data, tmp_path, init=str(encoder_run[1]), progress=False)
    model, meta = load_checkpoint(ckpt)
    assert model.cfg.heads.speed_prior and model.waypoint_head.speed_prior
    assert meta["pid"]["max_speed_mps"] == 4.0  # the agent's controller reads it from there
    encoder, encoder_meta = load_checkpoint(encoder_run[1])
    assert not encoder.waypoint_head.speed_prior  # stage 1's checkpoint: without
    assert TrainConfig(stage="encoder").max_speed_mps == 4.0 and encoder_meta["pid"]["max_speed_mps"] == 0.0
    # stage 1 writes no cap (a stage-2 run with none keeps --init's: the paper's none, not stage 1's default)


def test_pipeline_without_the_speed_input_gets_a_new_head_that_never_reads_it(data, encoder_run, tmp_path):
    prior = train(TrainConfig(stage="pipeline", steps=2, save_every=100, waypoint_prior="speed", **SMALL), data,
                  tmp_path / "prior", init=str(encoder_run[1]), progress=False)
    cfg = TrainConfig(stage="pipeline", steps=2, save_every=100, speed_input="off", waypoint_prior="none", **SMALL)
    ckpt = train(cfg, data, tmp_path / "blind", init=str(prior), progress=False)
    model, _meta = load_checkpoint(ckpt)
    assert not model.cfg.heads.speed_input and not model.cfg.heads.speed_prior
    head = model.waypoint_head
    feat = torch.randn(2, head.init.in_features - 1)
    assert torch.equal(head(feat, torch.tensor([0.0, 6.0])), head(feat, torch.zeros(2)))
    with pytest.raises(ValueError, match="speed_input"):
        TrainConfig(stage="pipeline", speed_input="off", waypoint_prior="speed")
    with pytest.raises(ValueError, match="speed_input"):
        TrainConfig(stage="pipeline", speed_input="none")


def test_pipeline_with_the_brake_flag_trains_it_and_the_agent_reads_it(data, encoder_run, tmp_path):
    cfg = TrainConfig(stage="pipeline", steps=2, save_every=100, brake_weight=0.5, **SMALL)
    ckpt = train(cfg, data, tmp_path, init=str(encoder_run[1]), progress=False)
    assert json.loads((ckpt / "config.json").read_text())["pid"]["brake_flag_min_speed_mps"] == 0.5
    log = [json.loads(x) for x in (tmp_path / "train_log.jsonl").read_text().splitlines()]
    assert all(r["brake_ce"] > 0 for r in log)
    model, _meta = load_checkpoint(ckpt)
    assert model.cfg.heads.brake and model.cfg.heads.w_brake == 0.5 and model.brake_head is not None
    r = eval_open_loop(ckpt, data, history=8, max_windows=4)
    assert 0.0 <= r["brake_accuracy"] <= 1.0 and 0 <= r["brake_positives"] <= r["brake_frames"] <= r["frames"]
    ds = WindowDataset(data, 8, 8, 1024)
    item = ds[0]
    assert item["brake"].shape == (8,) and item["brake"].dtype == torch.long


def test_brake_only_fits_the_flag_and_keeps_every_other_weight(data, encoder_run, tmp_path):
    base = train(TrainConfig(stage="pipeline", steps=2, save_every=100, max_speed_mps=4.0, **SMALL), data,
                 tmp_path / "base", init=str(encoder_run[1]), progress=False)
    cfg = TrainConfig(stage="pipeline", steps=2, save_every=100, brake_weight=0.5, brake_only=True, **SMALL)
    ckpt = train(cfg, data, tmp_path / "flag", init=str(base), progress=False)
    before, (model, meta) = load_checkpoint(base)[0].state_dict(), load_checkpoint(ckpt)
    after = model.state_dict()
    assert all(torch.equal(v, after[k]) for k, v in before.items())  # the driving weights, as they were
    assert meta["pid"]["max_speed_mps"] == 4.0  # and the controller's settings: the cap of --init is kept
    assert any(k.startswith("brake_head.") for k in after) and not any(k.startswith("brake_head.") for k in before)


def test_open_loop_figures(data, encoder_run):
    r = eval_open_loop(encoder_run[1], data, history=8, max_windows=4)
    assert r["windows"] == 4 and r["frames"] > 0
    assert 0.0 < r["ade_m"] < 100.0 and r["fde_m"] >= 0.0 and 0.0 <= r["completion_accuracy"] <= 1.0


def test_the_agent_drives_at_the_sensors_level_through_the_runner(data, encoder_run, tmp_path):
    from langauto.routes import default_route_file, load_routes
    from langauto.runner import RunConfig, run_route

    cfg = TrainConfig(stage="pipeline", steps=2, save_every=100, **SMALL)
    ckpt = train(cfg, data, tmp_path / "p", init=str(encoder_run[1]), progress=False)
    route = load_routes(default_route_file("tiny"))[0]
    route = dataclasses.replace(route, end_s_m=route.start_s_m + 20.0)  # a short stretch: 21 s of timeout
    row, log = run_route(route, 0, RunConfig(agent="bevdriver", agent_options={"checkpoint": str(ckpt)}))
    assert row["access"] == "sensors" and row["isolation"] == "process" and row["agent"] == "bevdriver"
    assert not row["status"].startswith(("Failed - agent", "Failed - crash", "Failed - invalid")), row["status"]
    assert len(log.steps) > 50
    from bevdriver.checkpoint import content_hash

    assert row["agent_provenance"] == {"checkpoint": content_hash(ckpt)}  # the row names its checkpoint
    # the log (as read back from its file) has the agent's own numbers of each step: the desired speed
    # its waypoints ask for before the controller's cap, and after it
    notes = [s.notes for s in log.steps]
    assert all({"desired_raw_mps", "desired_mps", "p_done"} <= set(n) for n in notes)
    assert all(n["desired_mps"] <= min(n["desired_raw_mps"], 4.0) + 1e-3 for n in notes)
    # the LiDAR guard (an agent option): a ring of returns 3.2 m around the car (whatever way this barely
    # trained model's waypoints point, its corridor meets the ring under the 2 m stop gap) stops the car;
    # the same returns on the road leave it alone
    from bevdriver.agent import BEVDriverAgent
    from langauto.agents.base import Observation
    from langauto.dataset import CAMERAS, frame_dir, read_frame

    frame = read_frame(frame_dir(next(p for p in data.iterdir() if p.is_dir()), 0))
    aa, zz = torch.meshgrid(torch.arange(0.0, 6.283, 0.05), torch.arange(0.0, 1.6, 0.2), indexing="ij")
    ring = torch.stack([3.2 * aa.cos(), 3.2 * aa.sin(), zz, torch.ones_like(aa)], -1).reshape(-1, 4).numpy()
    floor = ring.copy()
    floor[:, 2] = 0.0
    assert BEVDriverAgent(str(ckpt)).guard is None  # off unless asked for
    agent = BEVDriverAgent(str(ckpt), guard={"stop_gap_m": 2.0})
    assert agent.guard.stop_gap_m == 2.0
    for lidar, stops in ((ring, True), (floor, False)):
        agent.reset(None)
        obs = Observation(0, 0.0, 3.0, "Follow this road.", cameras=dict(zip(CAMERAS, frame.rgb)), lidar=lidar)
        control = agent.act(obs)
        if stops:  # a cap of 0: full brake at 3 m/s
            assert agent.last_guard[0] == 0.0 and control.brake == 1.0 and control.throttle == 0.0
        else:
            assert agent.last_guard == (float("inf"), float("inf"))
    with pytest.raises(ValueError, match="guard"):
        BEVDriverAgent(str(ckpt), guard="yes")


def test_train_config_rejects_unknown_keys_and_bad_values():
    assert TrainConfig.from_dict({"steps": 5}) == dataclasses.replace(TrainConfig(), steps=5)
    with pytest.raises(ValueError, match="stepz"):
        TrainConfig.from_dict({"stepz": 5})
    for bad in ({"stage": "nope"}, {"history": 41}, {"batch_size": 0}, {"qformer": "half"}, {"lateral_loss": "l3"},
                {"llm_train": "some"}, {"turn_repeat": 0}, {"road_weight": -1.0}, {"waypoint_prior": "accel"},
                {"longitudinal_loss": "huber"}, {"max_speed_mps": -1.0}, {"max_speed_mps": float("nan")},
                {"road_weight": float("inf")}, {"lane_weight": -1.0}, {"brake_weight": -0.1}, {"brake_only": True},
                {"brake_only": True, "brake_weight": 0.5, "stage": "encoder"}, {"waypoint_target": "lane"},
                {"lr": float("inf")}, {"lr": 0.0}, {"encoder_lr": float("nan")}, {"weight_decay": -0.1},
                {"grad_clip": 0.0}, {"warmup_lr": float("inf")}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            TrainConfig(**bad)


def test_the_command_line_takes_switches_as_switches(tmp_path, capsys):
    from bevdriver.train import main

    base = ["pipeline", "--data", str(tmp_path), "--out", str(tmp_path / "run")]
    assert main([*base, "--brake-only"]) == 1  # a switch: True, so it asks for the flag's weight
    assert "brake_only: needs brake_weight" in capsys.readouterr().err
    assert main([*base, "--steps", "0"]) == 1  # without it: False (the old type=bool made any value True)
    assert "brake_only" not in capsys.readouterr().err
    assert main(["encoder", "--data", str(tmp_path), "--out", str(tmp_path / "e"), "--cache", str(tmp_path)]) == 1
    assert "a feature cache is for the pipeline stage" in capsys.readouterr().err


def test_the_safety_heads_are_fitted_alone_and_the_agent_caps_its_speed_with_them(data, encoder_run, tmp_path):
    from bevdriver.agent import BEVDriverAgent
    from bevdriver.train_safety import SafetyTrainConfig, main as safety_main, train_safety
    from langauto.agents.base import Observation
    from langauto.dataset import CAMERAS, frame_dir, read_frame

    base = train(TrainConfig(stage="pipeline", steps=2, save_every=100, max_speed_mps=4.0, **SMALL), data,
                 tmp_path / "base", init=str(encoder_run[1]), progress=False)
    cfg = SafetyTrainConfig(steps=3, batch_size=4, val_episodes=0, lidar_points=1024, log_every=1, threads=1)
    ckpt = train_safety(cfg, data, base, tmp_path / "safety", progress=False)
    before, (model, meta) = load_checkpoint(base)[0].state_dict(), load_checkpoint(ckpt)
    after = model.state_dict()
    assert all(torch.equal(v, after[k]) for k, v in before.items())  # every driving weight, as it was
    assert model.safety_head is not None and meta["safety"]["objects"] and meta["pid"]["max_speed_mps"] == 4.0
    assert len((tmp_path / "safety" / "train_log.jsonl").read_text().splitlines()) == 3
    assert BEVDriverAgent(str(ckpt), safety=False).safety is None
    # a rule that stops for any light outside any junction: the cap reaches the controller
    meta["safety"].update(light_p=0.0, junction_p=1.0)
    (ckpt / "config.json").write_text(json.dumps(meta))
    agent = BEVDriverAgent(str(ckpt))
    assert agent.safety is not None and agent.safety.light_p == 0.0 and agent.safety.road
    road_rule = meta["safety"].pop("road")  # a rule written before the road head existed: its rule is off
    (ckpt / "config.json").write_text(json.dumps(meta))
    assert road_rule is True and BEVDriverAgent(str(ckpt)).safety.road is False
    agent.reset(None)
    ep = next(p for p in data.iterdir() if p.is_dir())
    frame = read_frame(frame_dir(ep, 0))
    obs = Observation(0, 0.0, 2.0, "Follow this road.", cameras=dict(zip(CAMERAS, frame.rgb)), lidar=frame.lidar)
    control = agent.act(obs)
    assert agent.last_limit == (0.0, "light") and control.brake == 1.0 and control.throttle == 0.0
    # the held-out figures, on frames the heads saw (the fixture has one episode)
    from bevdriver.train_safety import _gather, figures, labels_of
    from bevdriver.train import cache_features

    feats = cache_features(model, data, tmp_path / "safety" / "features", 1024, progress=False)
    fig = figures(model.safety_head, _gather(feats, labels_of(feats), sorted(feats)), agent.safety)
    assert fig["frames"] > 50 and 0.0 <= fig["light_accuracy"] <= 1.0 and 0.0 <= fig["junction_accuracy"] <= 1.0
    assert 0.0 <= fig["road_cell_accuracy"] <= 1.0 and fig["offroad_recall"] is not None
    # stage 2 from it keeps the heads and their rule (the encoder stays frozen)
    again = train(TrainConfig(stage="pipeline", steps=1, save_every=100, **SMALL), data, tmp_path / "again",
                  init=str(ckpt), progress=False)
    assert load_checkpoint(again)[0].safety_head is not None and "safety" in json.loads(
        (again / "config.json").read_text())
    with pytest.raises(ValueError, match="val_episodes"):
        train_safety(dataclasses.replace(cfg, val_episodes=1), data, base, tmp_path / "bad", progress=False)
    assert safety_main(["--data", str(data), "--init", str(tmp_path / "nothing"), "--out", str(tmp_path / "x")]) == 1
    assert safety_main(["--data", str(data), "--init", str(base), "--out", str(tmp_path / "x"), "--occupied-p", "2"]) == 1


def test_the_lane_head_is_fitted_on_recorded_frames_and_the_agent_moves_its_waypoints_with_it(data, encoder_run,
                                                                                             tmp_path):
    from bevdriver.agent import BEVDriverAgent
    from bevdriver.lane import LaneConfig, lane_hash, lane_shift
    from bevdriver.train_lane import LaneTrainConfig, main as lane_main, train_lane
    from langauto.agents.base import Observation
    from langauto.dataset import CAMERAS, frame_dir, read_frame

    cfg = LaneTrainConfig(steps=4, batch_size=4, stride=4, val_towns="", log_every=1)
    folder = train_lane(cfg, data, tmp_path / "lane", progress=False)
    run = json.loads((tmp_path / "lane" / "run.json").read_text())
    assert run["train_frames"] == 25 and run["held_out"] == {}  # 100 frames, every 4th; nothing held out
    assert len((tmp_path / "lane" / "train_log.jsonl").read_text().splitlines()) == 4
    with pytest.raises(ValueError, match="val_towns"):
        train_lane(dataclasses.replace(cfg, val_towns="Town01"), data, tmp_path / "bad", progress=False)
    assert lane_main(["--data", str(tmp_path / "nothing"), "--out", str(tmp_path / "x")]) == 1
    ckpt = train(TrainConfig(stage="pipeline", steps=1, save_every=100, **SMALL), data, tmp_path / "p",
                 init=str(encoder_run[1]), progress=False)
    assert BEVDriverAgent(str(ckpt)).lane is None  # off unless asked for
    agent = BEVDriverAgent(str(ckpt), lane={"path": str(folder), "offset_gain": 1.0})
    assert agent.lane.cfg == LaneConfig(offset_gain=1.0) and agent.provenance["lane"] == lane_hash(folder)
    agent.reset(None)
    frame = read_frame(frame_dir(next(p for p in data.iterdir() if p.is_dir()), 10))
    agent.act(Observation(0, 0.0, 3.0, "Follow this road.", cameras=dict(zip(CAMERAS, frame.rgb)), lidar=frame.lidar))
    seen = agent.last_lane
    assert seen == agent.lane.estimate(frame.lidar)
    # what drives is the model's own waypoints moved by the rule: the controller aims between the first two
    import numpy as np

    moved = lane_shift(agent.last_model_waypoints, seen, agent.lane.cfg)
    assert np.allclose(agent.last_waypoints, moved) and not np.allclose(moved, agent.last_model_waypoints)
    assert agent.last_notes["lane_offset_m"] == seen.offset_m and 0.0 <= agent.last_notes["lane_p_junction"] <= 1.0
    assert agent.controller.last.aim_xy == pytest.approx(tuple((moved[0] + moved[1]) / 2))
    from bevdriver.agent import DEFAULT_LANE

    assert BEVDriverAgent(str(ckpt), lane=True).provenance["lane"] == lane_hash(DEFAULT_LANE)  # the committed head
    for bad, match in (("nowhere", "not a lane folder"), ({"offset_gain": 1.0}, "path"), (3, "lane folder"),
                       ({"path": str(folder), "cell_m": 0.5}, "raster")):
        with pytest.raises(ValueError, match=match):
            BEVDriverAgent(str(ckpt), lane=bad)


def test_a_torn_last_log_line_is_dropped_and_a_broken_one_named():
    from bevdriver.train import _log_step

    assert _log_step('{"step": 7, "loss": 1.0}', 3, last=False) == 7
    assert _log_step('{"step": 8, "lo', 4, last=True) == float("inf")  # torn by the kill: dropped
    with pytest.raises(ValueError, match="line 4: not JSON"):
        _log_step('{"step": 8, "lo', 4, last=False)
    with pytest.raises(ValueError, match="line 2: expected"):
        _log_step('{"loss": 1.0}', 2, last=False)


@pytest.mark.slow
def test_training_killed_between_two_saves_resumes_to_the_weights_of_a_run_never_killed(data, encoder_run, tmp_path):
    """SIGKILL to `bevdriver train` once its log shows a step past its first save (every 2 steps); the same
    command again resumes from the last save and ends with the weights of the run that was never killed."""
    import os
    import signal
    import subprocess
    import sys
    import time

    def command(out):
        return [sys.executable, "-m", "bevdriver.cli", "train", "--data", str(data), "--init", str(encoder_run[1]),
                "--out", str(out), "--steps", "9", "--save-every", "2", "--batch-size", "2", "--history", "8",
                "--clip-stride", "8", "--lidar-points", "1024", "--warmup-steps", "2", "--log-every", "1",
                "--threads", "1", "--workers", "0", "--quiet"]

    killed = tmp_path / "killed"
    proc = subprocess.Popen(command(killed), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    log, deadline = killed / "train_log.jsonl", time.monotonic() + 600
    while time.monotonic() < deadline and not (log.exists() and log.read_text().count("\n") >= 3):
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done = log.read_text().count("\n")
    assert 3 <= done < 9 and not (killed / "checkpoint" / "weights.pt").exists()  # killed part-way
    before_s = json.loads(log.read_text().splitlines()[1])["wall_s"]  # step 2's, the first save's
    for out in (killed, tmp_path / "whole"):
        assert subprocess.run(command(out), capture_output=True, timeout=900).returncode == 0
    a = torch.load(killed / "checkpoint" / "weights.pt", weights_only=True)
    b = torch.load(tmp_path / "whole" / "checkpoint" / "weights.pt", weights_only=True)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    rows = [json.loads(x) for x in log.read_text().splitlines()]
    assert [r["step"] for r in rows] == list(range(1, 10))  # the steps after the last save logged again once
    walls = [r["wall_s"] for r in rows]  # the seconds to reach each step, the killed run's included
    assert walls == sorted(walls) and walls[1] == before_s and walls[-1] > before_s > 0
