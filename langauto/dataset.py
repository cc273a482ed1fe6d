"""The dataset contract: how a sensor frame becomes files, and files (or a live frame) become arrays.

The recorder (:mod:`langauto.collect`), the training datasets (:mod:`bevdriver.data`) and an agent
at inference all go through this module, so a frame read back from disk and the same frame seen
live give identical arrays (no train/eval skew):

- :func:`encode_frame` ``(cameras, lidar) -> {file name: bytes}``: what the recorder writes;
- :func:`decode_frame` ``({file name: bytes}) -> FrameArrays``: what the datasets read;
- :func:`live_frame` ``(cameras, lidar) -> FrameArrays``: what an agent computes from
  ``Observation.cameras`` / ``Observation.lidar``; it is ``decode_frame(encode_frame(...))``, the
  recorded round trip itself (JPEG quality 90 encode + decode, float16 LiDAR).

Layout of an episode folder (frames at 10 Hz)::

    <episode>/frames/000042/                 frame_dir(episode, 42): one folder per frame
        rgb_front.jpg rgb_left.jpg rgb_right.jpg rgb_rear.jpg     JPEG quality 90, 4:2:0, RGB
        depth_front.png depth_left.png depth_right.png             uint16 cm along the axis (<= 655.35 m)
        semantic_front.png semantic_left.png semantic_right.png    uint8 CARLA class ids
        lidar.npy             (P, 4) float16: x, y, z (m, ego frame), intensity (0..1)
        lidar_semantic.npy    (P,) uint8 CARLA class ids
        detection.npy         (20, 20, 7) float16 InterFuser grid (see sumo_scenarios.sensors.labels)
        birdview.png          (S, S) uint8 CARLA class ids, top-down
        measurements.json     LMDrive's keys where they apply, 50 future positions (see langauto.collect)
        actors.json

Ego frame: x forward, y left, z up (m), origin on the road under the box centre. numpy and Pillow
only: nothing here imports torch.
"""

from __future__ import annotations

import io
import json
import pickle
import shutil
from collections.abc import Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

CAMERAS = ("front", "left", "right", "rear")  # the order of FrameArrays.rgb
LABEL_CAMERAS = ("front", "left", "right")  # cameras whose depth and semantic images are written
FRAME_HZ = 10.0  # frames per second
FUTURE_STEPS = 50  # future positions per frame: 5 s at 10 Hz
WAYPOINT_STEPS = (5, 10, 15, 20, 25)  # frames ahead of the 5 waypoints: 0.5 s, 1.0 s, ... 2.5 s
JPEG_QUALITY = 90
JPEG_SUBSAMPLING = 2  # Pillow's code for 4:2:0 (its default at quality 90)
LIDAR_COLUMNS = ("x", "y", "z", "intensity")
LIDAR_DTYPE = np.float16  # on disk; arrays are float32
DETECTION_SHAPE = (20, 20, 7)
LIGHT_CLASSES = ("red", "yellow", "green", "none")  # light_class() index; "none": no light within 40 m, or off

FRAMES_DIR = "frames"
LIDAR_FILE = "lidar.npy"
LIDAR_SEMANTIC_FILE = "lidar_semantic.npy"
DETECTION_FILE = "detection.npy"
BIRDVIEW_FILE = "birdview.png"
MEASUREMENTS_FILE = "measurements.json"
ACTORS_FILE = "actors.json"


def rgb_file(camera: str) -> str:
    return f"rgb_{camera}.jpg"


def depth_file(camera: str) -> str:
    return f"depth_{camera}.png"


def semantic_file(camera: str) -> str:
    return f"semantic_{camera}.png"


SENSOR_FILES = tuple(rgb_file(c) for c in CAMERAS) + (LIDAR_FILE,)  # what decode_frame reads


def frame_name(step: int) -> str:
    """A frame folder's name: the simulation step, six digits (``000042``)."""
    if step < 0:
        raise ValueError(f"step: expected >= 0, got {step}")
    return f"{step:06d}"


def frame_dir(episode_dir: str | Path, step: int) -> Path:
    return Path(episode_dir) / FRAMES_DIR / frame_name(step)


@dataclass(frozen=True)
class FrameArrays:
    """One sensor frame as the model sees it."""

    rgb: np.ndarray  # (4, H, W, 3) uint8, cameras in CAMERAS order
    lidar: np.ndarray  # (P, 4) float32: x, y, z (m, ego frame), intensity; float16-exact values


def _check_cameras(cameras: Mapping[str, np.ndarray]) -> list[np.ndarray]:
    names = set(cameras)
    if names != set(CAMERAS):
        missing, extra = sorted(set(CAMERAS) - names), sorted(names - set(CAMERAS))
        raise ValueError(f"cameras: expected exactly {CAMERAS}, missing {missing}, unknown {extra}")
    images = [np.asarray(cameras[c]) for c in CAMERAS]
    for c, img in zip(CAMERAS, images):
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"cameras[{c!r}]: expected (H, W, 3) uint8 RGB, got {img.shape} {img.dtype}")
        if img.shape != images[0].shape:
            raise ValueError(f"cameras[{c!r}]: expected the front camera's size {images[0].shape}, got {img.shape}")
    return images


def _check_lidar(lidar: np.ndarray) -> np.ndarray:
    pts = np.asarray(lidar)
    if pts.ndim != 2 or pts.shape[1] != len(LIDAR_COLUMNS) or not np.issubdtype(pts.dtype, np.floating):
        raise ValueError(f"lidar: expected (P, 4) float (x, y, z, intensity), got {pts.shape} {pts.dtype}")
    return pts


def _npy(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    return buf.getvalue()


def _png(array: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="PNG")
    return buf.getvalue()


def encode_frame(cameras: Mapping[str, np.ndarray], lidar: np.ndarray) -> dict[str, bytes]:
    """The sensor files of one frame: ``rgb_<camera>.jpg`` for the four cameras and ``lidar.npy``.

    cameras: name -> (H, W, 3) uint8 RGB, exactly the names of CAMERAS, one size;
    lidar: (P, 4) float (x, y, z, intensity, ego frame), stored as float16.
    """
    from PIL import Image

    files = {}
    for c, img in zip(CAMERAS, _check_cameras(cameras)):
        buf = io.BytesIO()
        Image.fromarray(np.ascontiguousarray(img)).save(buf, format="JPEG", quality=JPEG_QUALITY,
                                                        subsampling=JPEG_SUBSAMPLING)
        files[rgb_file(c)] = buf.getvalue()
    files[LIDAR_FILE] = _npy(_check_lidar(lidar).astype(LIDAR_DTYPE))
    return files


def decode_frame(files: Mapping[str, bytes]) -> FrameArrays:
    """FrameArrays from a frame's file contents (name -> bytes; names other than SENSOR_FILES are ignored)."""
    from PIL import Image

    missing = [n for n in SENSOR_FILES if n not in files]
    if missing:
        raise KeyError(f"frame files: missing {missing}")
    rgb = None
    for i, c in enumerate(CAMERAS):
        with Image.open(io.BytesIO(files[rgb_file(c)]), formats=["JPEG"]) as im:
            if im.mode != "RGB":
                im = im.convert("RGB")
            im.load()
            if rgb is None:
                rgb = np.empty((len(CAMERAS), im.height, im.width, 3), dtype=np.uint8)  # (4, H, W, 3)
            elif (im.height, im.width) != rgb.shape[1:3]:
                raise ValueError(f"{rgb_file(c)}: expected {rgb.shape[1:3]} like the front camera, got {im.size[::-1]}")
            rgb[i] = np.asarray(im)
    return FrameArrays(rgb, _lidar_of(files[LIDAR_FILE]))


def _lidar_of(data: bytes) -> np.ndarray:
    pts = np.load(io.BytesIO(data), allow_pickle=False)
    if pts.ndim != 2 or pts.shape[1] != len(LIDAR_COLUMNS):
        raise ValueError(f"{LIDAR_FILE}: expected (P, 4), got {pts.shape}")
    return pts.astype(np.float32)


def live_frame(cameras: Mapping[str, np.ndarray], lidar: np.ndarray) -> FrameArrays:
    """What a recorded frame reads back as, from live sensors (``Observation.cameras``, ``.lidar``)."""
    return decode_frame(encode_frame(cameras, lidar))


def read_frame(folder: str | Path) -> FrameArrays:
    """FrameArrays of a recorded frame folder (through :func:`decode_frame`)."""
    folder = Path(folder)
    return decode_frame({n: (folder / n).read_bytes() for n in SENSOR_FILES})


def encode_labels(depth_m: Mapping[str, np.ndarray], semantic: Mapping[str, np.ndarray], lidar_semantic: np.ndarray,
                  detection: np.ndarray, bev: np.ndarray) -> dict[str, bytes]:
    """The label files of one frame. depth_m, semantic: camera -> (H, W) (LABEL_CAMERAS are written);
    lidar_semantic (P,) class ids; detection (20, 20, 7); bev (S, S) class ids."""
    files = {}
    for c in LABEL_CAMERAS:
        depth_cm = np.clip(np.asarray(depth_m[c]) * 100.0, 0, 65535).astype(np.uint16)  # cm; the sky saturates
        files[depth_file(c)] = _png(depth_cm)
        files[semantic_file(c)] = _png(np.asarray(semantic[c]).astype(np.uint8))
    det = np.asarray(detection)
    if det.shape != DETECTION_SHAPE:
        raise ValueError(f"detection: expected {DETECTION_SHAPE}, got {det.shape}")
    files[LIDAR_SEMANTIC_FILE] = _npy(np.asarray(lidar_semantic).astype(np.uint8))
    files[DETECTION_FILE] = _npy(det.astype(np.float16))
    files[BIRDVIEW_FILE] = _png(np.asarray(bev).astype(np.uint8))
    return files


def write_frame(folder: str | Path, files: Mapping[str, bytes]) -> None:
    """Write a frame folder atomically: into ``<folder>.tmp``, then renamed (complete or absent)."""
    folder = Path(folder)
    tmp = folder.with_name(folder.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    for name, data in files.items():
        (tmp / name).write_bytes(data)
    tmp.rename(folder)


class FileError(ValueError):
    """A file of the dataset contract (or a folder of them) that is not what it should be; names it."""


@contextmanager
def reading(path: str | Path):
    """Whatever goes wrong reading ``path`` (a missing key, a wrong type, a corrupt file) is raised again
    as one FileError (a ValueError) that names it: ``with reading(folder): meas["speed"] ...``."""
    try:
        yield
    except FileError:
        raise  # names its own file (one read inside another's)
    except KeyError as exc:
        raise FileError(f"{path}: missing field {exc}") from exc
    except ValueError as exc:
        raise FileError(f"{path}: {exc}") from exc
    except (TypeError, OSError, EOFError, RuntimeError, pickle.UnpicklingError) as exc:
        raise FileError(f"{path}: {type(exc).__name__}: {exc}") from exc


def read_json(path: str | Path, kind: type = dict):
    """A JSON file that must hold a ``kind`` (dict or list); a ValueError naming the file otherwise."""
    with reading(path):
        value = json.loads(Path(path).read_text())
    if not isinstance(value, kind):
        raise FileError(f"{path}: expected a JSON {'object' if kind is dict else 'list'}, got {type(value).__name__}")
    return value


def read_clips(ep_dir: str | Path) -> list[dict]:
    """An episode's instruction clips (``clips.json``), each checked: int start <= end (and shown_end >= end
    where given), str text, bool misleading."""
    path = Path(ep_dir) / "clips.json"
    clips = read_json(path).get("clips")
    if not isinstance(clips, list):
        raise FileError(f"{path}: field 'clips': expected a list")
    for k, c in enumerate(clips):
        ints = [c.get(f) for f in ("start", "end", "shown_end") if f in c] if isinstance(c, dict) else []
        if not isinstance(c, dict) or "start" not in c or "end" not in c or any(
                isinstance(v, bool) or not isinstance(v, int) for v in ints):
            raise FileError(f"{path}: clip {k}: expected integer 'start' and 'end' frames, got {c!r:.80}")
        if not 0 <= c["start"] <= c["end"] <= c.get("shown_end", c["end"]):
            raise FileError(f"{path}: clip {k}: expected 0 <= start <= end <= shown_end, got {ints}")
        if not isinstance(c.get("text"), str) or not isinstance(c.get("misleading", False), bool):
            raise FileError(f"{path}: clip {k}: expected a 'text' string and a true/false 'misleading'")
    return clips


def read_measurements(folder: str | Path) -> dict:
    return read_json(Path(folder) / MEASUREMENTS_FILE)


def read_lidar(folder: str | Path) -> np.ndarray:
    """(P, 4) float32 LiDAR of a recorded frame, as :func:`read_frame` gives it (without the cameras)."""
    path = Path(folder) / LIDAR_FILE
    with reading(path):
        return _lidar_of(path.read_bytes())


def read_detection(folder: str | Path) -> np.ndarray:
    """(20, 20, 7) float32 detection grid."""
    return np.load(Path(folder) / DETECTION_FILE, allow_pickle=False).astype(np.float32)


def _read_png(path: Path) -> np.ndarray:
    from PIL import Image

    with Image.open(path, formats=["PNG"]) as im:
        return np.asarray(im)


def read_semantic(folder: str | Path, camera: str = "front") -> np.ndarray:
    """(H, W) uint8 CARLA class ids of one camera (one of LABEL_CAMERAS)."""
    return _read_png(Path(folder) / semantic_file(camera)).astype(np.uint8)


def read_depth(folder: str | Path, camera: str = "front") -> np.ndarray:
    """(H, W) float32 metres along the optical axis (1 cm steps; 655.35 m at most)."""
    return _read_png(Path(folder) / depth_file(camera)).astype(np.float32) / 100.0


def read_birdview(folder: str | Path) -> np.ndarray:
    """(S, S) uint8 CARLA class ids (rows ahead -> behind, columns left -> right)."""
    return _read_png(Path(folder) / BIRDVIEW_FILE).astype(np.uint8)


def episode_rig(episode: dict) -> str:
    """The sensor rig an episode was rendered with (its episode.json's ``rig``; an episode recorded before
    the field was written had the recorder's default rig, ``default``)."""
    rig = episode.get("rig", "default")
    if not isinstance(rig, str):
        raise ValueError(f"episode {episode.get('route_id', '?')}: field rig: expected a rig name, got {rig!r}")
    return rig


def dataset_rig(root: str | Path) -> str:
    """The one rig a dataset folder's episodes (its index.json) were rendered with (ValueError for a mix)."""
    index = Path(root) / "index.json"
    rigs = {episode_rig(ep) for ep in read_json(index, list)} if index.exists() else set()
    if len(rigs) > 1:
        raise ValueError(f"{root}: episodes rendered with several rigs ({', '.join(sorted(rigs))}): one per dataset")
    return rigs.pop() if rigs else "default"


def light_class(state: str) -> int:
    """Index in LIGHT_CLASSES of a light label ('red', 'yellow', 'green', 'off' or 'none'; 'off' is 'none')."""
    name = "none" if state == "off" else state
    if name not in LIGHT_CLASSES:
        raise ValueError(f"light state: expected one of {LIGHT_CLASSES} or 'off', got {state!r}")
    return LIGHT_CLASSES.index(name)


def waypoint_targets(future_positions) -> np.ndarray:
    """(5, 2) float32 waypoints (x forward, y left, m) from a frame's 50 future positions (its ego frame).

    ``future_positions[k - 1]`` is where the ego is k frames later, so WAYPOINT_STEPS pick 0.5 s ... 2.5 s.
    """
    fut = np.asarray(future_positions, dtype=np.float32)
    if fut.shape != (FUTURE_STEPS, 2):
        raise ValueError(f"waypoints: expected ({FUTURE_STEPS}, 2) future positions, got {fut.shape}")
    return fut[[k - 1 for k in WAYPOINT_STEPS]]


WAYPOINT_TARGETS = ("driven", "route", "plan")  # the positions the expert drove | moved onto the route's
# centreline | of the expert's own plan at the frame (they stop where it stops)


def checked_target(target: str) -> str:
    """``target`` if it is one of WAYPOINT_TARGETS; ValueError otherwise."""
    if target not in WAYPOINT_TARGETS:
        raise ValueError(f"waypoint_target: expected one of {WAYPOINT_TARGETS}, got {target!r}")
    return target


def frame_waypoints(meas: dict, target: str = "driven") -> tuple[np.ndarray, np.ndarray]:
    """A frame's training waypoints ((5, 2) float32, ego frame) and which are real targets ((5,) bool).

    ``target`` driven: the expert's future positions (``future_waypoints``, LMDrive's target);
    route: the same positions moved onto the route's centreline (``route_waypoints``, recorder
    format 3), which point back to the lane's centre from wherever the frame's car is; plan: the
    expert's own plan at the frame (``plan_waypoints``, format 4), which stop where it stops (all five
    are targets: the plan is known at the frame, not driven later).
    """
    key = {"driven": "future_waypoints", "route": "route_waypoints", "plan": "plan_waypoints"}[checked_target(target)]
    if key not in meas:
        since = {"route": 3, "plan": 4}.get(target)
        raise ValueError(f"field {key!r} missing (recorded before format {since}: collect again, or train on the "
                         "driven waypoints)" if since else f"field {key!r} missing")
    if target == "plan":  # the plan is known at the frame itself: every waypoint is a target
        return waypoint_targets(meas[key]), np.ones(len(WAYPOINT_STEPS), dtype=bool)
    return waypoint_targets(meas[key]), waypoint_valid(meas)


def waypoint_valid(meas: dict) -> np.ndarray:
    """(5,) bool: which of a frame's 5 waypoints are real targets: the positions really driven
    (``future_known``; datasets before format 2: all), the one rule every loader reads."""
    known = meas.get("future_known", FUTURE_STEPS)
    if isinstance(known, bool) or not isinstance(known, int):
        raise ValueError(f"field 'future_known': expected an int, got {known!r}")
    return np.array([k <= known for k in WAYPOINT_STEPS])


def fixed_points(lidar: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """A LiDAR sweep cut or zero-padded to ``n`` points: ((n, 4) float32, (n,) bool real point).

    Cutting keeps evenly strided points (deterministic, every ring kept: the sweep is channel-major,
    top channel first, so its first n points would be the upper rings only).
    """
    pts = _check_lidar(lidar)
    p = len(pts)
    out = np.zeros((n, len(LIDAR_COLUMNS)), dtype=np.float32)
    valid = np.zeros(n, dtype=bool)
    if p > n:
        out[:] = pts[(np.arange(n) * p) // n]
        valid[:] = True
    else:
        out[:p] = pts
        valid[:p] = True
    return out, valid
