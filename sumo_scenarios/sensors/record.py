"""Rerun recordings (``.rrd``) of a run: cameras, LiDAR, actor boxes, the ego's path, labels, scalars.

Everything is logged on the ``sim_time`` timeline (seconds). Camera images are JPEG-compressed
and the LiDAR is subsampled (``lidar_stride``) so a frame costs tens of kB, not the ~0.5 MB of
a full point cloud. ``rerun run.rrd`` opens it; ``rerun rrd verify run.rrd`` checks it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sumo_scenarios.sensors.semantic import NAMES, PALETTE


class Recorder:
    def __init__(self, path: Path, name: str = "langauto", lidar_stride: int = 4, jpeg_quality: int = 80):
        import rerun as rr  # heavy import, only when recording

        self.rr = rr
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.rec = rr.RecordingStream(name, recording_id=f"{name}-{self.path.stem}")
        self.rec.save(str(self.path))
        self.lidar_stride, self.quality = lidar_stride, jpeg_quality
        self._path_xy: list[tuple[float, float]] = []
        labels = [rr.AnnotationInfo(id=i, label=n, color=tuple(int(c) for c in PALETTE[i])) for i, n in enumerate(NAMES)]
        self.rec.log("/", rr.AnnotationContext(labels), static=True)

    def log(self, state, frame=None, control=None) -> None:
        """One step: the world state, optionally its sensor frame and the control applied."""
        rr, rec = self.rr, self.rec
        rec.set_time("sim_time", duration=float(state.time_s))
        e = state.ego
        self._path_xy.append((e.x_m, e.y_m))
        rec.log("world/ego", rr.Boxes3D(centers=[(e.x_m, e.y_m, 0.8)], half_sizes=[(e.length_m / 2, e.width_m / 2, 0.8)],
                                        rotation_axis_angles=[rr.RotationAxisAngle(axis=(0, 0, 1), radians=e.yaw_rad)],
                                        colors=[(255, 40, 40)]))
        rec.log("world/ego_path", rr.LineStrips3D([[(x, y, 0.1) for x, y in self._path_xy]], colors=[(255, 80, 80)]))
        if state.actors:
            rec.log("world/actors", rr.Boxes3D(
                centers=[(a.x_m, a.y_m, 0.8) for a in state.actors],
                half_sizes=[(a.length_m / 2, a.width_m / 2, 0.8) for a in state.actors],
                rotation_axis_angles=[rr.RotationAxisAngle(axis=(0, 0, 1), radians=a.yaw_rad) for a in state.actors],
                labels=[a.id for a in state.actors]))
        else:
            rec.log("world/actors", rr.Clear(recursive=False))
        rec.log("scalars/speed_mps", rr.Scalars(e.speed_mps))
        if control is not None:
            rec.log("scalars/steer", rr.Scalars(control.steer))
            rec.log("scalars/throttle", rr.Scalars(control.throttle))
            rec.log("scalars/brake", rr.Scalars(control.brake))
        if frame is None:
            return
        for name, cam in frame.cameras.items():
            rec.log(f"cameras/{name}/rgb", rr.Image(cam.rgb).compress(jpeg_quality=self.quality))
            rec.log(f"cameras/{name}/semantic", rr.SegmentationImage(cam.semantic))
            rec.log(f"cameras/{name}/depth", rr.DepthImage(cam.depth_m.astype(np.float16), meter=1.0))
        pts = frame.lidar[:: self.lidar_stride]
        sem = frame.lidar_semantic[:: self.lidar_stride]
        rec.log("ego/lidar", rr.Points3D(pts[:, :3], class_ids=sem, radii=0.05))
        lb = frame.labels
        rec.log("labels/bev", rr.SegmentationImage(lb.bev))
        rec.log("labels/detection_occupancy", rr.Image((lb.detection[..., 0] * 255).astype(np.uint8)))
        rec.log("labels/light", rr.TextLog(f"light {lb.light_state}, stop sign {lb.stop_sign}, junction {lb.junction}"))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
