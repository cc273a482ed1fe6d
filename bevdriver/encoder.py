"""InterFuser-style BEV encoder: four cameras + a LiDAR BEV raster -> BEV tokens.

Cameras go through one shared image ResNet (stride 32), the LiDAR raster through a ResNet-18 (stride
``lidar_stride``: 32, or 16 / 8 with its later stages left out);
both are projected to ``d_model`` and get a learned positional embedding per feature-map cell and
a sensor embedding (front, left, right, rear, lidar). A transformer encoder runs over
``[BEV queries (G*G); light token; frame token; sensor tokens]`` and keeps the first ``G*G + 2``
outputs: the BEV grid (row-major, row 0 farthest ahead, column 0 farthest left: the detection
grid's layout, each token covering a (20/G) x (20/G) m patch of it) and two global tokens (the
traffic-light token and the frame token the temporal contrastive loss reads).

LiDAR raster (:func:`rasterize_lidar`), ego frame (x forward, y left, z up from the road): cells of
``lidar_cell_m`` over x in [-12, 28) m and y in [-20, 20) m (the rig's BEV label extent; 80 x 80
cells at 0.5 m in tiny, 160 x 160 at 0.25 m in paper). Row 0 is the farthest ahead, column 0 the
farthest left. Channels: points below ``lidar_split_z_m`` (ground), points between it and
``lidar_max_z_m`` (obstacles), both as min(count / 5, 1) like TransFuser's histogram, and the
largest intensity in the cell. All-zero rows are padding (ClipDataset zero-pads) and ignored.
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F

from bevdriver.config import EncoderConfig
from bevdriver.resnet import BUILDERS, resnet18

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
HIST_MAX = 5.0  # points per cell that saturate a histogram channel


def rasterize_lidar(points: torch.Tensor, cfg: EncoderConfig) -> torch.Tensor:
    """(B, P, 4) float x, y, z, intensity (ego frame, m) -> (B, 3, H, W) float in [0, 1]."""
    b, p, _ = points.shape
    h, w = cfg.raster_hw
    x, y, z, inten = points.unbind(-1)  # each (B, P)
    row = torch.floor((cfg.lidar_ahead_m - x) / cfg.lidar_cell_m).long()  # (B, P)
    col = torch.floor((cfg.lidar_side_m - y) / cfg.lidar_cell_m).long()  # (B, P)
    real = points.abs().sum(-1) > 0  # (B, P) all-zero rows are padding
    keep = real & (row >= 0) & (row < h) & (col >= 0) & (col < w) & (z < cfg.lidar_max_z_m)  # (B, P)
    chan = (z >= cfg.lidar_split_z_m).long()  # (B, P) 0 ground, 1 obstacle
    batch = torch.arange(b, device=points.device)[:, None].expand(b, p)  # (B, P)
    cell = (batch * h + row.clamp(0, h - 1)) * w + col.clamp(0, w - 1)  # (B, P) flat cell index
    keep_f = keep.float().flatten()  # (B*P,)
    hist = torch.zeros(2, b * h * w, device=points.device)  # (2, B*H*W)
    hist.index_put_((chan.flatten(), cell.flatten()), keep_f, accumulate=True)
    peak = torch.zeros(b * h * w, device=points.device)  # (B*H*W,)
    peak.scatter_reduce_(0, cell.flatten(), inten.flatten().clamp(0, 1) * keep_f, reduce="amax")
    hist = (hist / HIST_MAX).clamp(max=1.0).view(2, b, h, w).transpose(0, 1)  # (B, 2, H, W)
    return torch.cat([hist, peak.view(b, 1, h, w)], dim=1)  # (B, 3, H, W)


def normalize_images(rgb: torch.Tensor, hw: tuple[int, int], mode: str = "imagenet") -> torch.Tensor:
    """(N, 3, H, W) uint8 -> (N, 3, h, w) float resized to ``hw``: ImageNet-normalised (``imagenet``) or
    each image's channels standardised over its own pixels (``per_image``)."""
    x = rgb.float() / 255.0  # (N, 3, H, W)
    if tuple(x.shape[-2:]) != tuple(hw):
        x = F.interpolate(x, size=hw, mode="bilinear", align_corners=False)  # (N, 3, h, w)
    if mode == "per_image":
        mean = x.mean(dim=(2, 3), keepdim=True)  # (N, 3, 1, 1)
        std = x.std(dim=(2, 3), keepdim=True).clamp(min=1.0 / 255.0)  # (N, 3, 1, 1) a flat image stays finite
        return (x - mean) / std
    mean = x.new_tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = x.new_tensor(IMAGENET_STD).view(1, 3, 1, 1)
    return (x - mean) / std


def _strided(n: int, stride: int = 32) -> int:  # output size of the ResNet stem + stages (each ceil(n / 2))
    for _ in range(int(math.log2(stride))):
        n = math.ceil(n / 2)
    return n


class BEVEncoder(nn.Module):
    def __init__(self, cfg: EncoderConfig):
        super().__init__()
        self.cfg = cfg
        d = cfg.d_model
        self.image = BUILDERS[cfg.image_backbone](num_classes=0, width=cfg.image_width)
        self.lidar = resnet18(num_classes=0, in_channels=3, width=cfg.lidar_width)
        self.lidar_stage = int(math.log2(cfg.lidar_stride)) - 1  # 4 (stride 32), 3 (16) or 2 (8)
        self.lidar.keep_stages(self.lidar_stage)
        self.image_proj = nn.Conv2d(self.image.channels[3], d, 1)
        self.lidar_proj = nn.Conv2d(self.lidar.channels[self.lidar_stage - 1], d, 1)
        self.image_grid = (_strided(cfg.image_hw[0]), _strided(cfg.image_hw[1]))
        rh, rw = cfg.raster_hw
        self.lidar_grid = (_strided(rh, cfg.lidar_stride), _strided(rw, cfg.lidar_stride))
        n_img, n_lid = self.image_grid[0] * self.image_grid[1], self.lidar_grid[0] * self.lidar_grid[1]
        self.image_pos = nn.Parameter(torch.randn(1, 1, n_img, d) * 0.02)  # shared by the cameras
        self.lidar_pos = nn.Parameter(torch.randn(1, n_lid, d) * 0.02)
        self.sensor_emb = nn.Parameter(torch.randn(5, d) * 0.02)  # front, left, right, rear, lidar
        self.queries = nn.Parameter(torch.randn(1, cfg.n_tokens, d) * 0.02)  # BEV grid + light + frame
        layer = nn.TransformerEncoderLayer(d, cfg.heads, cfg.ffn, cfg.dropout, activation="gelu", batch_first=True,
                                           norm_first=True)
        self.transformer = nn.TransformerEncoder(layer, cfg.layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(d)

    @property
    def front_channels(self) -> int:  # channels of the stride-8 front-camera map (for the segmentation head)
        return self.image.channels[1]

    def forward(self, rgb: torch.Tensor, lidar: torch.Tensor, return_aux: bool = False):
        """rgb (B, 4, 3, H, W) uint8 (front, left, right, rear), lidar (B, P, 4) float32 ->
        tokens (B, G*G + 2, d). With ``return_aux``: also {'front_s8': (B, C8, h/8, w/8) backbone map,
        'front_tokens': (B, d, h/32, w/32) encoder outputs at the front camera's cells}."""
        b, ncam = rgb.shape[:2]
        d, (gh, gw) = self.cfg.d_model, self.image_grid
        img = normalize_images(rgb.flatten(0, 1), self.cfg.image_hw, self.cfg.image_norm)  # (B*4, 3, h, w)
        feats = self.image.features(img)  # 4 maps, the last (B*4, C, gh, gw)
        cam = self.image_proj(feats[3]).flatten(2).transpose(1, 2)  # (B*4, gh*gw, d)
        cam = cam.view(b, ncam, gh * gw, d) + self.image_pos + self.sensor_emb[:ncam, None, :]  # (B, 4, gh*gw, d)
        raster = rasterize_lidar(lidar.float(), self.cfg)  # (B, 3, RH, RW)
        lid = self.lidar_proj(self.lidar.features(raster)[-1]).flatten(2).transpose(1, 2)  # (B, lh*lw, d)
        lid = lid + self.lidar_pos + self.sensor_emb[4]  # (B, lh*lw, d)
        n = self.cfg.n_tokens
        x = torch.cat([self.queries.expand(b, -1, -1), cam.flatten(1, 2), lid], dim=1)  # (B, n + 4*gh*gw + lh*lw, d)
        x = self.norm(self.transformer(x))  # (B, S, d)
        tokens = x[:, :n]  # (B, G*G + 2, d)
        if not return_aux:
            return tokens
        front = x[:, n:n + gh * gw].transpose(1, 2).reshape(b, d, gh, gw)  # (B, d, gh, gw)
        s8 = feats[1].view(b, ncam, *feats[1].shape[1:])[:, 0]  # (B, C8, h/8, w/8) front camera
        return tokens, {"front_s8": s8, "front_tokens": front}
