"""Route videos (MP4, OpenCV): what the agent saw and did, one frame per 0.1 s step.

Two layouts, both drawn at 640 x 560 pixels and written at 512 x 448, with the same heads-up strip at the bottom (the instruction
shown, misleading ones marked, the notice, speed, steer/throttle/brake, the running RC/IS/DS, an
infraction flashed for 1 s when it happens):

- **sensors** (``langauto run --video``): the front camera large, with the agent's predicted
  waypoints projected into it when the agent exposes them (``last_waypoints``, ego frame); the
  left, rear and right cameras below it; the birdview and the LiDAR seen from above beside it.
- **top-down** (``langauto video EPISODE_LOG``): an episode log holds no images, so it gives the
  route, the track driven so far and the ego's box, ego-centred and heading up (40 m across), with
  the same strip.
- ``langauto video RECORDING.rrd`` (``--record``) gives the sensors layout from the recording's JPEG
  cameras, birdview, LiDAR and scalars; a recording holds no instruction, scores or waypoints.

Encoded by ``cv2.VideoWriter`` with ``mp4v`` (MPEG-4 Part 2, the encoder the opencv-python-headless
wheel's FFmpeg carries for .mp4; H.264 is not in it) at 10 fps. Drawing happens in RGB; frames are
turned to OpenCV's BGR only when written.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

FPS = 10  # one frame per 0.1 s simulation step
FOURCC = "mp4v"
WIDTH, HEIGHT = 640, 560  # both layouts, as drawn
# as written: the drawn frame shrunk by 0.8 (INTER_AREA). mp4v has no rate control in the wheel; the
# shrinking averages away the rain streaks' and LiDAR points' pixel noise: about half the bytes
# (measured on recorded rain frames: 27.6 -> 14.4 kB a frame; dry 9.0 -> 5.1), the text still legible
OUT_WIDTH, OUT_HEIGHT = 512, 448
MAIN_H, HUD_H = 480, 80  # the picture above, the heads-up strip below
FLASH_FRAMES = 10  # an infraction stays flashed for 1 s
TOPDOWN_PX_PER_M = 12.0  # 480 px = 40 m across
TEXT, DIM, WARN, BAD = (235, 235, 235), (150, 150, 150), (255, 165, 0), (255, 60, 60)


@dataclass(frozen=True)
class Hud:
    """What the strip says at one step (the control as applied; scores of the episode so far)."""

    time_s: float
    speed_mps: float
    steer: float  # [-1, 1], + right
    throttle: float
    brake: float
    instruction: str = ""
    notice: str = ""
    misleading: bool = False
    rc: float = 0.0  # percent
    is_: float = 1.0
    ds: float = 0.0  # percent
    new_infractions: tuple[str, ...] = ()  # kinds counted at this step
    title: str = ""
    scored: bool = True  # False: no scores to show (a recording)


def _cv2():
    import cv2  # heavy import, only when a video is made

    return cv2


def _text(img, s: str, org, color=TEXT, scale=0.42, width_px: int | None = None, thick=1, shadow=False) -> None:
    """ASCII text at ``org`` (left, baseline), shrunk and then cut to fit ``width_px``; ``shadow``: outlined
    in black (on pictures)."""
    cv2 = _cv2()
    s = s.encode("ascii", "replace").decode()
    font = cv2.FONT_HERSHEY_SIMPLEX
    if width_px:
        while scale > 0.34 and cv2.getTextSize(s, font, scale, thick)[0][0] > width_px:
            scale -= 0.02
        while len(s) > 4 and cv2.getTextSize(s, font, scale, thick)[0][0] > width_px:
            s = s[:-4] + "..."
    if shadow:
        cv2.putText(img, s, org, font, scale, (0, 0, 0), thick + 2, cv2.LINE_AA)
    cv2.putText(img, s, org, font, scale, color, thick, cv2.LINE_AA)


def _fit(img: np.ndarray, w: int, h: int) -> np.ndarray:
    """``img`` resized into a (h, w) box keeping its aspect, centred on black."""
    cv2 = _cv2()
    ih, iw = img.shape[:2]
    k = min(w / iw, h / ih)
    nw, nh = max(1, int(round(iw * k))), max(1, int(round(ih * k)))
    out = np.zeros((h, w, 3), np.uint8)
    y0, x0 = (h - nh) // 2, (w - nw) // 2
    out[y0:y0 + nh, x0:x0 + nw] = cv2.resize(img, (nw, nh), interpolation=cv2.INTER_LINEAR if k > 1 else
                                             cv2.INTER_AREA)
    return out


def project_waypoints(waypoints: np.ndarray, camera, out_w: int, out_h: int) -> np.ndarray:
    """(K, 2) ego-frame points on the road (z 0) -> (M, 2) pixel positions in a camera image drawn
    ``out_w`` x ``out_h``; points closer than 0.5 m in front of the camera are left out."""
    wp = np.asarray(waypoints, dtype=np.float64).reshape(-1, 2)
    c, s = math.cos(math.radians(camera.yaw_deg)), math.sin(math.radians(camera.yaw_deg))
    dx, dy, dz = wp[:, 0] - camera.x_m, wp[:, 1] - camera.y_m, -camera.z_m
    xc, yc = c * dx + s * dy, -s * dx + c * dy  # camera frame: x forward, y left, z up
    keep = xc > 0.5
    f = camera.focal_px
    u = camera.width / 2 - f * yc[keep] / xc[keep]
    v = camera.height / 2 - f * dz / xc[keep]
    return np.stack([u * out_w / camera.width, v * out_h / camera.height], axis=1)


def _bars(hud: Hud, w: int = 160, h: int = 120) -> np.ndarray:
    """Speed and the control as applied: a steer bar about its centre, throttle and brake bars."""
    cv2 = _cv2()
    img = np.full((h, w, 3), 18, np.uint8)
    _text(img, f"{hud.speed_mps * 3.6:5.1f} km/h", (8, 22), TEXT, 0.55)
    rows = (("steer", hud.steer, (90, 170, 255), True), ("throttle", hud.throttle, (60, 200, 90), False),
            ("brake", hud.brake, BAD, False))
    for i, (name, v, color, centred) in enumerate(rows):
        y = 44 + i * 26
        _text(img, name, (8, y + 4), DIM, 0.38)
        x0, x1 = 66, w - 8
        cv2.rectangle(img, (x0, y - 6), (x1, y + 6), (60, 60, 60), 1)
        if centred:
            mid = (x0 + x1) // 2
            end = int(mid + max(-1.0, min(1.0, v)) * (x1 - x0) / 2)
            cv2.rectangle(img, (min(mid, end), y - 5), (max(mid, end), y + 5), color, -1)
            cv2.line(img, (mid, y - 8), (mid, y + 8), DIM, 1)
        else:
            cv2.rectangle(img, (x0, y - 5), (int(x0 + max(0.0, min(1.0, v)) * (x1 - x0)), y + 5), color, -1)
    return img


def _strip(hud: Hud, flash: str) -> np.ndarray:
    img = np.full((HUD_H, WIDTH, 3), 10, np.uint8)
    if hud.misleading:
        _text(img, "MISLEADING", (8, 22), WARN, 0.45, thick=1)
        _text(img, hud.instruction, (100, 22), WARN, 0.45, WIDTH - 108)
    else:
        _text(img, hud.instruction, (8, 22), TEXT, 0.45, WIDTH - 16)
    if hud.notice:
        _text(img, "notice: " + hud.notice, (8, 44), (120, 200, 255), 0.42, WIDTH - 16)
    score = f"t {hud.time_s:6.1f} s   " + (f"RC {hud.rc:5.1f}   IS {hud.is_:.3f}   DS {hud.ds:5.1f}" if hud.scored
                                            else "RC/IS: see the episode log")
    _text(img, score, (8, 68), TEXT, 0.45)
    if flash:
        _text(img, flash, (360, 68), BAD, 0.45, WIDTH - 368)
    elif hud.title:
        _text(img, hud.title, (360, 68), DIM, 0.4, WIDTH - 368)
    return img


class RouteVideo:
    """One route's MP4: ``add(...)`` a step at a time, ``close()`` at the end (no file before a frame)."""

    def __init__(self, path: Path, fps: int = FPS):
        self.path, self.fps = Path(path), fps
        self._writer = None
        self._flash, self._flash_left = "", 0
        self.frames = 0

    def _flash_text(self, hud: Hud) -> str:
        if hud.new_infractions:
            self._flash, self._flash_left = "INFRACTION: " + ", ".join(hud.new_infractions), FLASH_FRAMES
        if self._flash_left <= 0:
            return ""
        self._flash_left -= 1
        return self._flash

    def compose_sensors(self, frame, hud: Hud, waypoints: np.ndarray | None = None, rig=None) -> np.ndarray:
        """The sensors layout for one step: ``frame`` a SensorFrame, ``waypoints`` (K, 2) ego frame."""
        cv2 = _cv2()
        from sumo_scenarios.sensors.semantic import colorize
        from sumo_scenarios.sensors.sheet import lidar_image

        canvas = np.zeros((HEIGHT, WIDTH, 3), np.uint8)
        cams = frame.cameras
        front = _fit(cams["front"].rgb, 480, 360)
        if waypoints is not None and rig is not None:
            cam = next(c for c in rig.cameras if c.name == "front")
            ih, iw = cams["front"].rgb.shape[:2]
            k = min(480 / iw, 360 / ih)
            w, h = iw * k, ih * k
            px = project_waypoints(waypoints, cam, w, h) + [(480 - w) / 2, (360 - h) / 2]
            pts = [(int(round(u)), int(round(v))) for u, v in px if -1e4 < u < 1e4 and -1e4 < v < 1e4]
            for a, b in zip(pts, pts[1:]):
                cv2.line(front, a, b, (0, 255, 255), 2, cv2.LINE_AA)
            for p in pts:
                cv2.circle(front, p, 4, (255, 0, 255), -1, cv2.LINE_AA)
        canvas[:360, :480] = front
        for i, name in enumerate(("left", "rear", "right")):
            if name in cams:
                canvas[360:480, i * 160:(i + 1) * 160] = _fit(cams[name].rgb, 160, 120)
        canvas[:160, 480:] = _fit(colorize(frame.labels.bev), 160, 160)
        canvas[160:320, 480:] = lidar_image(frame.lidar, frame.lidar_semantic, 160)
        _text(canvas, "birdview", (486, 14), TEXT, 0.38, shadow=True)
        _text(canvas, "LiDAR from above", (486, 174), TEXT, 0.38, shadow=True)
        for i, name in enumerate(("front", "left", "rear", "right")):
            x, y = (8, 16) if name == "front" else ((i - 1) * 160 + 8, 376)
            _text(canvas, name, (x, y), TEXT, 0.4, shadow=True)
        canvas[360:480, 480:] = _bars(hud)
        return self._finish(canvas, hud)

    def compose_topdown(self, top: np.ndarray, hud: Hud) -> np.ndarray:
        """The top-down layout: ``top`` a (480, 480, 3) picture (see :func:`topdown_image`)."""
        canvas = np.zeros((HEIGHT, WIDTH, 3), np.uint8)
        canvas[:480, :480] = top
        canvas[:120, 480:] = _bars(hud)
        legend = (((110, 110, 110), "the route"), ((60, 200, 90), "driven"), ((255, 60, 60), "the ego"),
                  ((255, 165, 0), "collision"))
        for i, (color, what) in enumerate(legend):
            y = 150 + i * 20
            _cv2().rectangle(canvas, (490, y - 8), (502, y + 2), color, -1)
            _text(canvas, what, (510, y + 1), DIM, 0.4)
        _text(canvas, "top-down, 40 m", (490, 250), DIM, 0.4)
        _text(canvas, "(from the log)", (490, 268), DIM, 0.4)
        return self._finish(canvas, hud)

    def _finish(self, canvas: np.ndarray, hud: Hud) -> np.ndarray:
        cv2 = _cv2()
        flash = self._flash_text(hud)
        canvas[MAIN_H:] = _strip(hud, flash)
        if flash:
            cv2.rectangle(canvas, (2, 2), (WIDTH - 3, MAIN_H - 3), BAD, 5)
        return canvas

    def add(self, canvas: np.ndarray) -> None:
        cv2 = _cv2()
        if self._writer is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*FOURCC), self.fps,
                                           (OUT_WIDTH, OUT_HEIGHT))
            if not self._writer.isOpened():
                raise RuntimeError(f"{self.path}: OpenCV cannot write {FOURCC} video here")
        small = cv2.resize(canvas, (OUT_WIDTH, OUT_HEIGHT), interpolation=cv2.INTER_AREA)  # (448, 512, 3)
        self._writer.write(cv2.cvtColor(small, cv2.COLOR_RGB2BGR))
        self.frames += 1

    def close(self) -> Path | None:
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        return self.path if self.frames else None


def topdown_image(waypoints: np.ndarray, track: np.ndarray, pose: tuple[float, float, float],
                  collisions: np.ndarray | None = None, size: int = 480, px_per_m: float = TOPDOWN_PX_PER_M,
                  box_m: tuple[float, float] = (4.9, 2.1)) -> np.ndarray:
    """Ego-centred, heading up: the route ``waypoints`` (N, 2) and the driven ``track`` (M, 2) in the
    world frame, the ego's box at ``pose`` (x_m, y_m, yaw_rad), collision points (C, 2)."""
    cv2 = _cv2()
    img = np.full((size, size, 3), 28, np.uint8)
    x0, y0, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)

    def px(xy) -> np.ndarray:
        d = np.asarray(xy, dtype=np.float64).reshape(-1, 2) - (x0, y0)
        fwd, left = d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c  # ego frame
        return np.stack([size / 2 - left * px_per_m, size / 2 - fwd * px_per_m], axis=1).round().astype(np.int32)

    def near(xy) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return xy[np.hypot(xy[:, 0] - x0, xy[:, 1] - y0) < size / px_per_m]

    for k in range(-20, 21, 5):  # a 5 m grid, for the sense of speed
        off = int(size / 2 + k * px_per_m)
        cv2.line(img, (off, 0), (off, size), (40, 40, 40), 1)
        cv2.line(img, (0, off), (size, off), (40, 40, 40), 1)
    route = near(waypoints)
    if len(route) > 1:
        cv2.polylines(img, [px(route)], False, (110, 110, 110), max(2, int(3.5 * px_per_m)), cv2.LINE_AA)
    driven = near(track)
    if len(driven) > 1:
        cv2.polylines(img, [px(driven)], False, (60, 200, 90), 2, cv2.LINE_AA)
    half_l, half_w = box_m[0] / 2, box_m[1] / 2
    corners = np.array([(half_l, half_w), (half_l, -half_w), (-half_l, -half_w), (-half_l, half_w)])
    world = np.stack([x0 + corners[:, 0] * c - corners[:, 1] * s, y0 + corners[:, 0] * s + corners[:, 1] * c], 1)
    cv2.fillPoly(img, [px(world)], (255, 60, 60), cv2.LINE_AA)
    nose = px([(x0 + half_l * c, y0 + half_l * s)])[0]
    cv2.circle(img, (int(nose[0]), int(nose[1])), 3, (255, 255, 255), -1)
    if collisions is not None and len(collisions):
        for p in px(near(collisions)):
            cv2.drawMarker(img, (int(p[0]), int(p[1])), (255, 165, 0), cv2.MARKER_TILTED_CROSS, 16, 3)
    return img


def video_from_log(log_path: Path, out: Path) -> tuple[Path, int]:
    """The top-down video of an episode log (plain or .gz): (the MP4, frames)."""
    from langauto.episode import read_episode
    from langauto.metrics import RunningScore, passed_waypoints

    log, meta, _end = read_episode(Path(log_path))
    if not log.steps:
        raise ValueError(f"{log_path}: the episode log has no steps")
    waypoints = np.asarray(log.waypoints, dtype=np.float64)
    steps, log.steps = list(log.steps), []
    score = RunningScore(log, waypoints)
    video = RouteVideo(out)
    passed, track, hits = 0, [], []
    title = f"{meta.get('route_id', log.route_id)} rep {meta.get('rep', log.rep)}  {meta.get('agent', '')}"
    try:
        for k, rec in enumerate(steps):
            log.steps.append(rec)
            passed = passed_waypoints(waypoints, np.array([rec.x_m, rec.y_m]), passed)
            done = k == len(steps) - 1 and log.termination == "completed"
            new = score.update(passed, done)
            track.append((rec.x_m, rec.y_m))
            hits += [(c["ego"]["x_m"], c["ego"]["y_m"]) if "ego" in c else (rec.x_m, rec.y_m) for c in rec.collisions]
            hud = Hud(rec.time_s, rec.speed_mps, *rec.applied, rec.instruction, rec.notice, rec.misleading_index >= 0,
                      score.rc, score.is_, score.ds, tuple(i.kind for i in new), title)
            top = topdown_image(waypoints, np.asarray(track), (rec.x_m, rec.y_m, rec.yaw_rad), np.asarray(hits))
            video.add(video.compose_topdown(top, hud))
    finally:
        path = video.close()
    return path, video.frames


def read_video(path: Path) -> tuple[int, int, int, list[np.ndarray]]:
    """(frames, width, height, the first and last frames as RGB) by decoding the whole file with OpenCV."""
    cv2 = _cv2()
    cap = cv2.VideoCapture(str(path))
    n, first, last = 0, None, None
    try:
        while True:
            ok, bgr = cap.read()
            if not ok:
                break
            n += 1
            last = bgr
            if first is None:
                first = bgr
    finally:
        cap.release()
    if first is None:
        return 0, 0, 0, []
    return n, first.shape[1], first.shape[0], [cv2.cvtColor(f, cv2.COLOR_BGR2RGB) for f in (first, last)]


def read_rrd(path: Path) -> list[dict]:
    """The steps of a rerun recording (``--record``) that hold a front camera image, in time order: each a dict
    with ``time_s``, ``cameras`` (name -> RGB), ``bev`` (S, S) classes, ``lidar`` (P, 3), ``lidar_semantic``
    and the scalars that were logged (``speed_mps``, ``steer``, ``throttle``, ``brake``)."""
    cv2 = _cv2()
    from rerun.chunk import RrdReader

    steps: dict[int, dict] = {}
    for chunk in RrdReader(Path(path)).stream():
        entity = chunk.entity_path.strip("/")
        wanted = entity.startswith(("cameras/", "scalars/")) or entity in ("labels/bev", "ego/lidar")
        if chunk.is_static or not wanted:
            continue
        if entity.startswith("cameras/") and not entity.endswith("/rgb"):
            continue
        rb = chunk.to_record_batch()
        if "sim_time" not in rb.schema.names:
            continue
        times = rb.column("sim_time").cast("int64").to_numpy(zero_copy_only=False)
        for i, t in enumerate(times):
            d = steps.setdefault(int(t), {"time_s": int(t) / 1e9, "cameras": {}})
            if entity.endswith("/rgb"):
                blob = rb.column("EncodedImage:blob")[i].values[0].values.to_numpy(zero_copy_only=False)
                bgr = cv2.imdecode(np.asarray(blob, np.uint8), cv2.IMREAD_COLOR)
                if bgr is not None:
                    d["cameras"][entity.split("/")[1]] = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            elif entity == "labels/bev":
                fmt = rb.column("SegmentationImage:format")[i].values[0].as_py()
                buf = rb.column("SegmentationImage:buffer")[i].values[0].values.to_numpy(zero_copy_only=False)
                d["bev"] = np.asarray(buf, np.uint8).reshape(fmt["height"], fmt["width"])
            elif entity == "ego/lidar":
                xyz = rb.column("Points3D:positions")[i].values.to_pylist()
                d["lidar"] = np.asarray(xyz, np.float32).reshape(-1, 3)
                d["lidar_semantic"] = np.asarray(rb.column("Points3D:class_ids")[i].values.to_pylist(), np.uint8)
            else:
                d[entity.split("/")[1]] = float(rb.column("Scalars:scalars")[i].values[0].as_py())
    return [steps[t] for t in sorted(steps) if "front" in steps[t]["cameras"]]


def video_from_rrd(path: Path, out: Path) -> tuple[Path, int]:
    """The sensors video of a rerun recording: its cameras, birdview and LiDAR, speed and controls (a
    recording holds no instruction and no scores: the strip says so)."""
    from types import SimpleNamespace

    steps = read_rrd(path)
    if not steps:
        raise ValueError(f"{path}: the recording has no front camera images (was it made with --record?)")
    video = RouteVideo(out)
    try:
        for d in steps:
            cams = {k: SimpleNamespace(rgb=v) for k, v in d["cameras"].items()}
            bev = d.get("bev", np.zeros((160, 160), np.uint8))
            lidar = d.get("lidar", np.zeros((0, 3), np.float32))
            frame = SimpleNamespace(cameras=cams, labels=SimpleNamespace(bev=bev), lidar=lidar,
                                    lidar_semantic=d.get("lidar_semantic", np.zeros(len(lidar), np.uint8)))
            hud = Hud(d["time_s"], d.get("speed_mps", 0.0), d.get("steer", 0.0), d.get("throttle", 0.0),
                      d.get("brake", 0.0), "(a recording holds no instruction and no scores)", scored=False,
                      title=Path(path).name)
            video.add(video.compose_sensors(frame, hud))
    finally:
        path_out = video.close()
    return path_out, video.frames
