"""Route videos: written by ``langauto run --video`` and ``langauto video``, decoded back with OpenCV."""

import math

import numpy as np
import pytest

from langauto.agents.expert import ExpertAgent
from langauto.cli import main as cli
from langauto.episode import EpisodeLog, StepRecord
from langauto.metrics import evaluate, passed_waypoints
from langauto.metrics import RunningScore
from langauto.video import OUT_HEIGHT, OUT_WIDTH, project_waypoints, read_video, video_from_log
from sumo_scenarios.sensors.rig import CameraConfig


class WaypointsAgent(ExpertAgent):
    """The expert, exposing the route 3-15 m ahead as its predicted waypoints (ego frame), as BEVDriver does."""

    name = "waypoints"

    def act(self, obs):
        control = super().act(obs)
        e, path = obs.state.ego, self.info.centreline.xy
        k = int(np.argmin(np.hypot(path[:, 0] - e.x_m, path[:, 1] - e.y_m)))
        ahead = path[k + 3: k + 16: 3] - (e.x_m, e.y_m)
        c, s = math.cos(e.yaw_rad), math.sin(e.yaw_rad)
        self.last_waypoints = np.stack([ahead[:, 0] * c + ahead[:, 1] * s, -ahead[:, 0] * s + ahead[:, 1] * c], 1)
        return control


def test_waypoints_project_into_the_front_camera():
    cam = CameraConfig("front", 1.3, 0.0, 2.3, 0.0, 160, 120)
    px = project_waypoints(np.array([[11.3, 0.0], [11.3, 2.0], [0.5, 0.0]]), cam, 480, 360)
    assert len(px) == 2  # the point behind the camera is left out
    assert px[0, 0] == pytest.approx(240.0) and px[0, 1] > 180.0  # straight ahead: centre column, below the horizon
    assert px[1, 0] < px[0, 0]  # y left is left in the picture


def _hand_made_log() -> EpisodeLog:
    route = [(float(x), 0.0) for x in range(61)]
    steps = []
    for k in range(120):
        x = k * 0.5
        extra = {"collisions": ({"kind": "vehicle", "id": "bg1"},)} if k == 40 else {}
        edge = "x_y" if 60 <= k < 70 else "a_b"
        steps.append(StepRecord(step=k + 1, x_m=x, y_m=0.0, speed_mps=5.0, edge_id=edge, on_road=True,
                                instruction="Go straight.", misleading_index=3 if 10 <= k < 30 else -1,
                                applied=(0.0, 0.5, 0.0), time_s=(k + 1) * 0.1, **extra))
    return EpisodeLog("r", "TownX", "tiny", 0, 1, 0.1, route, ["a_b"], [], [30], steps, "completed")


def test_running_score_ends_at_evaluates_score():
    log = _hand_made_log()
    wp = np.asarray(log.waypoints)
    steps, log.steps = list(log.steps), []
    score, passed, flashed = RunningScore(log, wp), 0, []
    for k, rec in enumerate(steps):
        log.steps.append(rec)
        passed = passed_waypoints(wp, np.array([rec.x_m, rec.y_m]), passed)
        flashed += [(i.kind, i.step) for i in score.update(passed, k == len(steps) - 1)]
    r = evaluate(log)
    assert (score.rc, score.is_, score.ds) == (r.rc, r.is_, r.ds)
    assert r.infractions == {"collision_vehicle": 1, "stop_sign": 1} and r.off_route_pct > 0
    assert sorted(flashed) == [("collision_vehicle", 41), ("stop_sign", 64)]


def test_a_video_from_a_hand_made_episode_log(tmp_path):
    from langauto.episode import EpisodeWriter

    log = _hand_made_log()
    w = EpisodeWriter(tmp_path / "e.jsonl", EpisodeLog(**{**log.as_dict(), "steps": []}), {"route_id": "r", "rep": 0})
    for rec in log.steps:
        w.step(rec)
    w.end("completed", "", {"wall_s": 1.0, "steps_per_s": 1.0})
    path, frames = video_from_log(tmp_path / "e.jsonl", tmp_path / "e.mp4")
    n, width, height, _ = read_video(path)
    assert frames == n == 120 and (width, height) == (OUT_WIDTH, OUT_HEIGHT)


@pytest.mark.slow
@pytest.mark.sumo
@pytest.mark.render
def test_run_video_and_video_from_the_episode_log(tmp_path):
    from langauto.routes import default_route_file, load_routes, save_routes

    route = [r for r in load_routes(default_route_file("tiny")) if r.town == "Town01"][0]
    save_routes([route], tmp_path / "one.json")
    out = tmp_path / "run"
    assert cli(["run", "--agent", "tests.langauto.test_video:WaypointsAgent", "--routes", str(tmp_path / "one.json"),
                "--video", "--episode-logs", "--quiet", "--out", str(out)]) == 0
    videos = list((out / "videos").glob("*.mp4"))
    assert [v.name for v in videos] == [f"{route.id}_rep0.mp4"]
    log = out / "episodes" / f"{route.id}_rep0.jsonl.gz"
    import gzip

    steps = sum(1 for line in gzip.open(log, "rt") if line.startswith('{"step"'))
    n, width, height, (first, last) = read_video(videos[0])
    assert n == steps > 50 and (width, height) == (OUT_WIDTH, OUT_HEIGHT)
    assert videos[0].stat().st_size < 20_000 * n  # mp4v: ~10 kB a frame in clear weather (~25 in rain)
    # the waypoints (cyan line, magenta dots) are drawn into the front view
    front = last[:360, :480].astype(int)
    magenta = (front[..., 0] > 200) & (front[..., 1] < 80) & (front[..., 2] > 200)
    assert magenta.sum() > 20
    assert cli(["rescore", str(out)]) == 0  # a video changes no score
    mp4 = tmp_path / "top.mp4"
    assert cli(["video", str(log), "--out", str(mp4)]) == 0
    assert read_video(mp4)[:3] == (steps, OUT_WIDTH, OUT_HEIGHT)


@pytest.mark.sumo
@pytest.mark.render
def test_a_video_from_a_rerun_recording(tmp_path):
    rrd, mp4 = tmp_path / "r.rrd", tmp_path / "r.mp4"
    sheet = str(tmp_path / "s.png")
    assert cli(["render", "--town", "Town02", "--step", "8", "--record", str(rrd), "--out", sheet]) == 0
    assert cli(["video", str(rrd), "--out", str(mp4)]) == 0
    n, width, height, (first, _last) = read_video(mp4)
    assert n == 9 and (width, height) == (OUT_WIDTH, OUT_HEIGHT)  # steps 0..8, each with its four cameras
    assert first[:360, :480].std() > 10  # the front camera, not a blank
