"""The sensor rig: LMDrive's geometry, a small CPU default and named ``tiny`` and ``lmdrive`` presets.

Ego frame: x forward, y left, z up, origin at the centre of the ego's box on the road
surface. Mounts are (x, y, z) metres and yaw degrees (+ left, as in this frame; LMDrive's
left camera at -60 in CARLA's clockwise yaw is +60 here).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sumo_scenarios.configs import from_known


@dataclass(frozen=True)
class CameraConfig:
    name: str
    x_m: float
    y_m: float
    z_m: float
    yaw_deg: float  # + left (counter-clockwise seen from above)
    width: int = 160
    height: int = 120
    fov_deg: float = 100.0  # horizontal

    def __post_init__(self):
        if self.width <= 0 or self.height <= 0 or not 0 < self.fov_deg < 180:
            raise ValueError(f"camera {self.name}: width/height must be positive and 0 < fov_deg < 180")

    @property
    def focal_px(self) -> float:
        return self.width / 2 / np.tan(np.radians(self.fov_deg) / 2)

    def ray_dirs(self) -> np.ndarray:
        """(H*W, 3) unit ray directions in the ego frame, row-major from the top-left pixel."""
        f = self.focal_px
        u = np.arange(self.width) + 0.5 - self.width / 2  # (W,) right of centre
        v = np.arange(self.height) + 0.5 - self.height / 2  # (H,) below centre
        uu, vv = np.meshgrid(u, v)  # (H, W)
        d = np.stack([np.full_like(uu, f), -uu, -vv], axis=-1).reshape(-1, 3)  # camera: x fwd, y left, z up
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        c, s = np.cos(np.radians(self.yaw_deg)), np.sin(np.radians(self.yaw_deg))
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return (d @ rot.T).astype(np.float32)

    def forward(self) -> np.ndarray:
        y = np.radians(self.yaw_deg)
        return np.array([np.cos(y), np.sin(y), 0.0], dtype=np.float32)


@dataclass(frozen=True)
class LidarConfig:
    x_m: float = 1.3
    y_m: float = 0.0
    z_m: float = 2.5
    channels: int = 32
    azimuth_steps: int = 360  # rays per channel in one full sweep
    upper_deg: float = 10.0
    lower_deg: float = -30.0
    range_m: float = 85.0

    def __post_init__(self):
        if self.channels <= 0 or self.azimuth_steps <= 0 or self.range_m <= 0 or self.upper_deg <= self.lower_deg:
            raise ValueError("lidar: channels, azimuth_steps, range_m must be positive and upper_deg > lower_deg")

    def ray_dirs(self) -> np.ndarray:
        """(channels*azimuth_steps, 3) unit directions in the ego frame, channel-major, top channel first."""
        elev = np.radians(np.linspace(self.upper_deg, self.lower_deg, self.channels))  # (C,)
        az = np.radians(np.arange(self.azimuth_steps) * 360.0 / self.azimuth_steps)  # (A,) from +x, ccw
        ee, aa = np.meshgrid(elev, az, indexing="ij")  # (C, A)
        d = np.stack([np.cos(ee) * np.cos(aa), np.cos(ee) * np.sin(aa), np.sin(ee)], axis=-1)
        return d.reshape(-1, 3).astype(np.float32)


def _cams(width: int, height: int) -> tuple[CameraConfig, ...]:
    return (CameraConfig("front", 1.3, 0.0, 2.3, 0.0, width, height),
            CameraConfig("left", 1.3, 0.0, 2.3, 60.0, width, height),
            CameraConfig("right", 1.3, 0.0, 2.3, -60.0, width, height),
            CameraConfig("rear", -1.3, 0.0, 2.3, 180.0, width, height))


@dataclass(frozen=True)
class RigConfig:
    cameras: tuple[CameraConfig, ...] = _cams(160, 120)
    lidar: LidarConfig = LidarConfig()
    bev_size: int = 160  # birdview raster, pixels per side
    bev_resolution_m: float = 0.25  # metres per pixel (160 x 0.25 = 40 m)
    bev_ahead_m: float = 28.0  # how far the raster reaches ahead of the ego (the rest is behind)

    @classmethod
    def from_dict(cls, d: dict) -> "RigConfig":
        return from_known(cls, d, "rig")


def lmdrive(size: int = 224) -> RigConfig:
    """LMDrive's rig: four 100-degree cameras (square ``size`` images), 64-channel LiDAR, 900 per sweep."""
    return RigConfig(cameras=_cams(size, size), lidar=LidarConfig(channels=64, azimuth_steps=900))


# tiny: the default rig with the cameras at the tiny model's own input size (BEVDriverConfig's image_hw,
# 128 x 96), so nothing is rendered that the model shrinks away
PRESETS = {"default": RigConfig(), "tiny": RigConfig(cameras=_cams(128, 96)), "lmdrive": lmdrive()}
