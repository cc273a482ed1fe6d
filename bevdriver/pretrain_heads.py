"""The BEV encoder's pre-training heads and losses (dropped at inference).

- detection: InterFuser's 20 x 20 x 7 grid (labels.py layout: row 0 farthest ahead, column 0
  farthest left; channels occupancy, dx, dy, yaw, length, width, speed), each BEV token decoding its
  (20/G) x (20/G) block of cells. InterFuser's balanced L1: occupancy (after a sigmoid) averaged over
  the occupied cells and over the empty ones apart (half each), the other six channels only where the
  target cell is occupied (``detection_loss``).
- traffic light: CE over ``LIGHT_CLASSES`` (red, yellow, green, none-or-off) from the light token.
- front-view semantic segmentation: a PSP head (pyramid pooling at 1, 2, 3, 6) over the front
  camera's stride-8 backbone map joined with the encoder's front-camera tokens; focal loss with the
  paper's alpha 0.9 / gamma 5 plus CE weighted per class by ENet's 1 / ln(1.02 + frequency) over the
  batch's labels; logits are upsampled to the label size.
- temporal contrastive (SupCon form) on the frame token: frames of one episode at most 10 frames
  apart are positives, more than 50 apart (or from another episode) negatives, the rest ignored.

- road layout (not the paper's; ``w_road`` 0 by default): CE over ``ROAD_CLASSES``
  for each 1 m cell of the detection area (the birdview's road, markings, sidewalk), each BEV token
  decoding its block, as the detection grid: it makes the BEV tokens say where the lanes and the
  junction are, which no other target does.

- lane (not the paper's; ``w_lane`` 0 by default): L1 on the car's place in its lane, the
  recorder's ``route_offset_m`` (m, left +) and ``route_heading_rad`` (x ``lane_heading_scale_m``),
  read from all the BEV tokens together (each projected to a few features, then an MLP): the road
  target's 1 m cells in 4 m blocks leave the car's offset from its lane's centre out of the tokens
  (a probe on them: held-out R² 0.30).

Total = 0.3 det + 0.6 seg + 0.1 light + 0.2 contrastive (+ w_road road + w_lane lane) (``PretrainConfig``;
``use_light_loss`` False drops the light term, the paper's end-to-end ablation).
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from bevdriver.config import LIGHT_CLASSES, NUM_SEMANTIC_CLASSES, ROAD_CLASSES, EncoderConfig, PretrainConfig

DET_GRID, DET_CHANNELS = 20, 7
LANE_FEATURES = 16  # per BEV token, into the lane head


class PSPHead(nn.Module):
    """Pyramid Scene Parsing head: pooled context at several scales, merged with the input map."""

    def __init__(self, cin: int, hidden: int, classes: int, bins: tuple[int, ...] = (1, 2, 3, 6)):
        super().__init__()
        branch = max(8, cin // len(bins))
        # no BatchNorm on the pooled branches: a 1 x 1 map with batch 1 has no statistics
        self.stages = nn.ModuleList(nn.Sequential(nn.AdaptiveAvgPool2d(b), nn.Conv2d(cin, branch, 1), nn.ReLU())
                                    for b in bins)
        self.project = nn.Sequential(nn.Conv2d(cin + len(bins) * branch, hidden, 3, padding=1, bias=False),
                                     nn.BatchNorm2d(hidden), nn.ReLU(), nn.Dropout2d(0.1))
        self.classify = nn.Conv2d(hidden, classes, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        pooled = [F.interpolate(s(x), size=(h, w), mode="bilinear", align_corners=False) for s in self.stages]
        y = self.project(torch.cat([x, *pooled], dim=1))  # (B, hidden, h, w)
        return self.classify(y)  # (B, classes, h, w)


class PretrainHeads(nn.Module):
    def __init__(self, enc: EncoderConfig, cfg: PretrainConfig, front_channels: int):
        super().__init__()
        self.enc, self.cfg = enc, cfg
        d, self.block = enc.d_model, DET_GRID // enc.bev_grid
        self.detection = nn.Sequential(nn.Linear(d, d), nn.ReLU(), nn.Linear(d, self.block ** 2 * DET_CHANNELS))
        self.light = nn.Sequential(nn.Linear(d, d), nn.ReLU(), nn.Linear(d, len(LIGHT_CLASSES)))
        self.segmentation = PSPHead(front_channels + d, cfg.seg_hidden, NUM_SEMANTIC_CLASSES)
        self.contrast = nn.Sequential(nn.Linear(d, d), nn.ReLU(), nn.Linear(d, cfg.contrast_dim))
        self.road = nn.Sequential(nn.Linear(d, d), nn.ReLU(), nn.Linear(d, self.block ** 2 * len(ROAD_CLASSES)))
        self.lane_in = self.lane = None  # only where trained (a stage-1 run of before keeps its heads' layout)
        if cfg.w_lane > 0:
            self.lane_in = nn.Linear(d, LANE_FEATURES)
            self.lane = nn.Sequential(nn.Linear(enc.bev_grid ** 2 * LANE_FEATURES, d), nn.ReLU(), nn.Linear(d, 2))

    def forward(self, tokens: torch.Tensor, aux: dict) -> dict:
        """tokens (B, G*G + 2, d) and ``aux`` from ``BEVEncoder(..., return_aux=True)`` ->
        detection (B, 20, 20, 7), light_logits (B, 4), seg_logits (B, 23, h/8, w/8), embedding (B, e),
        road_logits (B, 4, 20, 20), lane (B, 2) (offset m, heading rad; with ``w_lane`` > 0)."""
        g = self.enc.bev_grid
        det = detection_grid(self.detection(tokens[:, :g * g]), g)  # (B, 20, 20, 7)
        s8 = aux["front_s8"]  # (B, C8, h8, w8)
        ctx = F.interpolate(aux["front_tokens"], size=s8.shape[-2:], mode="bilinear", align_corners=False)
        seg = self.segmentation(torch.cat([s8, ctx], dim=1))  # (B, 23, h8, w8)
        road = road_grid_logits(self.road(tokens[:, :g * g]), g)  # (B, 4, 20, 20)
        out = {"detection": det, "light_logits": self.light(tokens[:, -2]), "seg_logits": seg,
               "embedding": self.contrast(tokens[:, -1]), "road_logits": road}
        if self.lane is not None:
            out["lane"] = self.lane(self.lane_in(tokens[:, :g * g]).flatten(1))  # (B, 2): offset m, heading rad
        return out


def detection_grid(per_token: torch.Tensor, g: int) -> torch.Tensor:
    """(B, G*G, s*s*7) decoded per BEV token -> the (B, 20, 20, 7) grid (row 0 farthest ahead), its
    occupancy through a sigmoid; each token decodes its s x s block of cells (s = 20 / G)."""
    b, s = per_token.shape[0], DET_GRID // g
    det = per_token.view(b, g, g, s, s, DET_CHANNELS).permute(0, 1, 3, 2, 4, 5).reshape(b, DET_GRID, DET_GRID, -1)
    return torch.cat([torch.sigmoid(det[..., :1]), det[..., 1:]], dim=-1)  # (B, 20, 20, 7)


def road_grid_logits(per_token: torch.Tensor, g: int) -> torch.Tensor:
    """(B, G*G, s*s*4) decoded per BEV token -> (B, 4, 20, 20) logits over ``ROAD_CLASSES`` for the
    detection grid's cells (row 0 farthest ahead); each token decodes its s x s block (s = 20 / G)."""
    b, s = per_token.shape[0], DET_GRID // g
    road = per_token.view(b, g, g, s, s, len(ROAD_CLASSES))  # (B, G, G, s, s, 4)
    return road.permute(0, 5, 1, 3, 2, 4).reshape(b, len(ROAD_CLASSES), DET_GRID, DET_GRID)  # (B, 4, 20, 20)


def detection_loss(pred: torch.Tensor, target: torch.Tensor, calibrated: bool = False) -> torch.Tensor:
    """InterFuser's balanced L1 on (B, 20, 20, 7): half the occupancy error averaged over the occupied cells
    plus half its average over the empty ones, and the box/speed channels' error over the occupied cells.

    A plain mean over all cells has its minimum at "nothing anywhere": 0.4 % of the cells hold an
    object, and an encoder pre-trained on it carries no object positions. The balanced L1's
    minimum, in turn, is "occupied" wherever P(occupied) exceeds the occupied cells' share (0.4 %):
    right for pre-training (every object is asked for), useless as a detector on uncertain tokens.
    ``calibrated``: the occupancy by binary cross-entropy over all cells instead, whose minimum is
    P(occupied) itself (the safety heads, which threshold it)."""
    occ = target[..., 0] > 0.5  # (B, 20, 20)
    if calibrated:
        p = pred[..., 0].clamp(1e-6, 1 - 1e-6)  # (B, 20, 20) after the sigmoid
        loss = F.binary_cross_entropy(p, occ.float())
    else:
        err = (pred[..., 0] - target[..., 0]).abs()  # (B, 20, 20)
        loss = 0.5 * err[~occ].mean() if (~occ).any() else err.sum() * 0.0
        if occ.any():
            loss = loss + 0.5 * err[occ].mean()
    if occ.any():
        loss = loss + (pred[..., 1:] - target[..., 1:]).abs()[occ].mean()
    return loss


def segmentation_loss(logits: torch.Tensor, labels: torch.Tensor, alpha: float, gamma: float) -> torch.Tensor:
    """Focal + ENet-weighted CE. logits (B, C, h, w), labels (B, H, W) int class ids."""
    logits = F.interpolate(logits, size=labels.shape[-2:], mode="bilinear", align_corners=False)  # (B, C, H, W)
    labels = labels.long()
    logp = F.log_softmax(logits, dim=1).gather(1, labels[:, None]).squeeze(1)  # (B, H, W)
    focal = (-alpha * (1 - logp.exp()).pow(gamma) * logp).mean()
    freq = torch.bincount(labels.flatten(), minlength=logits.shape[1]).float() / labels.numel()  # (C,)
    weights = 1.0 / torch.log(1.02 + freq)  # (C,) ENet's class weighting
    return focal + F.cross_entropy(logits, labels, weight=weights)


def temporal_contrastive_loss(emb: torch.Tensor, episode: torch.Tensor, frame: torch.Tensor,
                              pos_frames: int = 10, neg_frames: int = 50, temperature: float = 0.1) -> torch.Tensor:
    """Supervised-contrastive loss over frame embeddings (N, e) with episode ids (N,) and frame indices (N,).
    Zero (with a graph) when no frame has a positive."""
    z = F.normalize(emb, dim=-1)  # (N, e)
    sim = z @ z.T / temperature  # (N, N)
    same = episode[:, None] == episode[None, :]  # (N, N)
    gap = (frame[:, None] - frame[None, :]).abs()  # (N, N)
    eye = torch.eye(len(z), dtype=torch.bool, device=z.device)
    pos = same & (gap <= pos_frames) & ~eye  # (N, N)
    neg = ~same | (gap > neg_frames)  # (N, N)
    anchors = pos.any(1)  # (N,)
    if not anchors.any():
        return emb.sum() * 0.0
    logits = sim.masked_fill(~(pos | neg), float("-inf"))  # (N, N) only positives and negatives compete
    log_prob = logits - torch.logsumexp(logits, dim=1, keepdim=True)  # (N, N)
    per_anchor = (log_prob.masked_fill(~pos, 0.0).sum(1) / pos.sum(1).clamp(min=1))  # (N,)
    return -per_anchor[anchors].mean()


def pretrain_loss(out: dict, targets: dict, cfg: PretrainConfig) -> tuple[torch.Tensor, dict]:
    """targets: detection (B, 20, 20, 7) float, light (B,) long (LIGHT_CLASSES index), seg (B, H, W) long,
    episode (B,) long and frame (B,) long (for the contrastive term), road (B, 20, 20) long (when
    ``w_road`` > 0), lane (B, 2) float (offset m, heading rad; when ``w_lane`` > 0). Returns (total, {name: value})."""
    parts = {"detection": detection_loss(out["detection"], targets["detection"]),
             "segmentation": segmentation_loss(out["seg_logits"], targets["seg"], cfg.focal_alpha, cfg.focal_gamma),
             "contrastive": temporal_contrastive_loss(out["embedding"], targets["episode"], targets["frame"],
                                                      cfg.contrast_pos_frames, cfg.contrast_neg_frames,
                                                      cfg.contrast_temperature)}
    total = cfg.w_detection * parts["detection"] + cfg.w_segmentation * parts["segmentation"]
    total = total + cfg.w_contrastive * parts["contrastive"]
    if cfg.use_light_loss:
        parts["light"] = F.cross_entropy(out["light_logits"], targets["light"].long())
        total = total + cfg.w_light * parts["light"]
    if cfg.w_road > 0:
        parts["road"] = F.cross_entropy(out["road_logits"], targets["road"].long())  # (B, 4, 20, 20) vs (B, 20, 20)
        total = total + cfg.w_road * parts["road"]
    if cfg.w_lane > 0:
        scale = out["lane"].new_tensor([1.0, cfg.lane_heading_scale_m])  # (2,) heading rad -> metres of offset
        parts["lane"] = ((out["lane"] - targets["lane"]).abs() * scale).mean()  # (B, 2) vs (B, 2)
        total = total + cfg.w_lane * parts["lane"]
    return total, {k: float(v.detach()) for k, v in parts.items()}


def light_index(state: str) -> int:
    """A labels ``light_state`` ('red', 'yellow', 'green', 'off', 'none') -> its LIGHT_CLASSES index."""
    return LIGHT_CLASSES.index(state) if state in LIGHT_CLASSES else LIGHT_CLASSES.index("none")
