"""BEVDriver's three training stages, on data written by ``langauto collect``.

``python -m bevdriver.train encoder  --data D --out RUN``  stage 1: the BEV encoder with InterFuser's
    detection grid, traffic-light state, front-view segmentation and the temporal contrastive loss
    (AdamW, lr 5e-4, backbone lr 2e-4, weight decay 0.05: the paper's).
``python -m bevdriver.train pipeline --data D --init RUN1/checkpoint --out RUN``  stage 2: the encoder
    frozen, its BEV tokens cached once per frame; the Q-Former, projection, LoRA adapters and heads
    trained on clips (AdamW wd 0.06, cosine 1e-4 -> 1e-5 after a warm-up from 1e-6; L1(waypoints) +
    0.2 CE(completion) on every frame of a clip).
``python -m bevdriver.train end_to_end --data D --init RUN1/checkpoint --out RUN``  stage 3, the
    ablation: the encoder unfrozen and trained with the driving loss (no traffic-light loss).

A run folder holds ``state.pt`` (everything to resume: weights, optimiser, schedule, step; written
atomically every ``save_every`` steps, so a killed run continues where it was), ``train_log.jsonl``
(one line per logged step; ``wall_s``: the seconds spent to reach it, over every run a kill resumed), ``loss.png`` and, at the end, ``checkpoint/`` (bevdriver.checkpoint).
Seeded and deterministic on CPU: the same data, config and seed give the same weights.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import torch
from torch.utils.data import DataLoader, Dataset

from langauto import dataset as D
from sumo_scenarios.configs import add_flags, flag_values, from_known

STAGES = ("encoder", "pipeline", "end_to_end")
BRAKE_MOVING_MPS = 0.5  # the brake flag learns (and acts) at or above this speed: the decision to stop, not the wait
TRAIN_TARGETS = D.WAYPOINT_TARGETS + ("mixed",)  # mixed: route on the expert's own episodes, plan on a student's
GO_TARGET_MPS = 1.0  # a standing frame whose expert asks for this much is a start (a "go" window)


_STAGE1_ONLY = ("lane_weight", "encoder_lr", "backbone_lr", "encoder_weight_decay")  # read by the encoder stage only
_STAGE23_ONLY = ("history", "clip_stride", "qformer", "lateral_loss", "longitudinal_loss", "llm_train", "waypoint_target",
                 "waypoint_prior", "speed_input", "max_speed_mps", "brake_weight", "brake_only", "weight_decay",
                 "turn_repeat", "end_repeat", "brake_repeat", "go_repeat", "still_keep")  # by stages 2-3 only
_PRESET_ONLY = ("preset", "llm_path", "road_weight")  # read only by a run that does not start from --init


@dataclass(frozen=True)
class TrainConfig:
    stage: str = "pipeline"  # encoder | pipeline | end_to_end
    preset: str = "tiny"  # the model preset when not starting from --init
    llm_path: str = ""  # a local HF causal-LM folder for the LLM (not starting from --init); "": the preset's
    steps: int = 2500
    batch_size: int = 8
    history: int = 16  # frames per training clip (<= the model's 40-frame history)
    clip_stride: int = 8  # a training window ends every this many frames of a clip (and at its end)
    lidar_points: int = 4096
    qformer: str = "query"  # query: the Q-Former's query side trained, MiniLM's text side kept | all
    # the defaults are the committed checkpoint's recipe (bevdriver.recipe's ``tiny``; its ``paper`` says the paper's)
    road_weight: float = 1.0  # stage 1 from a preset: the weight of the BEV road-layout loss (0: the paper's four)
    lane_weight: float = 1.0  # stage 1: the weight of the lane-place loss (0: none, from --init too; recorder format 3)
    lateral_loss: str = "l2"  # l1 (the paper's L1 on both coordinates) | l2: the lateral error squared
    longitudinal_loss: str = "l1"  # l1 (the paper's) | l2: the longitudinal error squared
    llm_train: str = "lora"  # lora: the LoRA adapters only (the paper's) | full: every LLM weight (a small LLM)
    #   | frozen: none, the adapters taken out (LMDrive's frozen LLM: only the Q-Former, projection and heads learn)
    waypoint_target: str = "route"  # stages 2-3: driven (the expert's future positions, LMDrive's) | route: moved
    #   onto the route's centreline (recorder format 3), pointing back to the lane's centre from wherever the car is
    #   (on a student's episodes: at the pace the car went, the student's or the expert's where it took over)
    #   | plan: the expert's own plan at each frame (format 4), which stops where the expert stops
    #   | mixed: route on the expert's own collections, plan on the episodes a distillation student drove
    waypoint_prior: str = "speed"  # stages 2-3: none (the paper's) | speed: the GRU head learns the change from driving on at the current speed
    speed_input: str = "on"  # stages 2-3: on: the waypoint head reads the ego speed (the paper's) | off: never (a new
    #   head where --init's read it; how fast to go must come from what the model sees)
    max_speed_mps: float = 4.0  # stages 2-3: the checkpoint's controller caps its desired speed here (0: --init's cap, if any)
    brake_weight: float = 0.0  # stages 2-3: > 0 adds the brake flag (not the paper's): CE on the expert's brake x this
    #   (a checkpoint that has the flag keeps training it at its own w_brake when this is 0)
    brake_only: bool = False  # stages 2-3, with brake_weight: fit the brake flag alone, every other weight kept frozen
    lr: float = 1e-4  # pipeline; the encoder stage uses encoder_lr / backbone_lr
    min_lr: float = 1e-5
    warmup_lr: float = 1e-6
    warmup_steps: int = 100  # the paper's 2000, scaled to the tiny recipe
    weight_decay: float = 0.06
    encoder_lr: float = 5e-4
    backbone_lr: float = 2e-4
    encoder_weight_decay: float = 0.05
    grad_clip: float = 1.0
    save_every: int = 100
    log_every: int = 10
    turn_repeat: int = 3  # stages 2-3: a window whose last frame turns (|y| > 1 m at 2.5 s) is drawn this often
    end_repeat: int = 3  # ... a window ending where its instruction is done (the completion target)
    brake_repeat: int = 1  # ... a window ending where the expert brakes while moving (1: as any other)
    go_repeat: int = 1  # ... a window ending where the expert, standing, asks to drive off (1: as any other)
    still_keep: int = 3  # ... of the windows standing still (< 0.3 m in 2.5 s), one in this many is used
    seed: int = 0
    threads: int = 2  # torch threads for training (no other process competes with it)
    workers: int = 1  # DataLoader processes

    def read_settings(self, from_init: bool) -> dict:
        """The settings this config's stage reads (``from_init``: it starts from a checkpoint, so the preset, the
        LLM and the road weight are that checkpoint's); two configs that agree on them train alike."""
        ignored = set(_STAGE23_ONLY if self.stage == "encoder" else _STAGE1_ONLY) | (
            set(_PRESET_ONLY) if from_init else set())
        return {k: v for k, v in dataclasses.asdict(self).items() if k not in ignored}

    def __post_init__(self):
        if self.stage not in STAGES:
            raise ValueError(f"stage: expected one of {STAGES}, got {self.stage!r}")
        for name in ("steps", "batch_size", "history", "clip_stride", "lidar_points", "save_every", "log_every",
                     "threads", "turn_repeat", "end_repeat", "brake_repeat", "go_repeat", "still_keep"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: expected >= 1, got {getattr(self, name)}")
        for name in ("max_speed_mps", "road_weight", "lane_weight", "brake_weight"):  # checked here, not when the checkpoint is written at the end
            if not math.isfinite(getattr(self, name)) or getattr(self, name) < 0:
                raise ValueError(f"{name}: expected a finite value >= 0, got {getattr(self, name)}")
        for name in ("lr", "encoder_lr", "backbone_lr", "grad_clip"):
            if not math.isfinite(getattr(self, name)) or getattr(self, name) <= 0:
                raise ValueError(f"{name}: expected a finite value > 0, got {getattr(self, name)}")
        for name in ("min_lr", "warmup_lr", "weight_decay", "encoder_weight_decay"):
            if not math.isfinite(getattr(self, name)) or getattr(self, name) < 0:
                raise ValueError(f"{name}: expected a finite value >= 0, got {getattr(self, name)}")
        for name, choices in (("lateral_loss", ("l1", "l2")), ("longitudinal_loss", ("l1", "l2")),
                              ("waypoint_prior", ("none", "speed")), ("waypoint_target", TRAIN_TARGETS),
                              ("speed_input", ("on", "off")),
                              ("llm_train", ("lora", "full", "frozen")),
                              ("qformer", ("query", "all"))):
            if getattr(self, name) not in choices:
                raise ValueError(f"{name}: expected {' or '.join(choices)}, got {getattr(self, name)!r}")
        if self.speed_input == "off" and self.waypoint_prior == "speed":
            raise ValueError("waypoint_prior: speed needs speed_input on (the prior is driving on at the current speed; "
                             "with the speed input off, give waypoint_prior none)")
        if self.brake_only and (self.brake_weight <= 0 or self.stage == "encoder"):
            raise ValueError("brake_only: needs brake_weight > 0 (the flag it fits) and stage 2 or 3")
        if self.history > 40:
            raise ValueError(f"history: expected <= 40 (the model's window), got {self.history}")

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        return from_known(cls, d, "TrainConfig")


# ------------------------------------------------------------------------------------------- data
class WindowDataset(Dataset):
    """Training windows over a dataset's clips: each ends every ``stride`` frames of the span its
    instruction was shown (``shown_end``: past a clip's 20 s cap, as an agent keeps seeing it) and at
    the span's end, and holds up to ``history`` frames from the clip's start on (as the agent's
    history, which starts afresh at each new instruction). Frames come as cached BEV tokens
    (``features``: episode folder -> (frames, S, d) float16 tensor and the frame steps) or, without,
    as sensor inputs. ``root``: one dataset folder or several (aggregated distillation rounds)."""

    def __init__(self, root, history: int, stride: int, lidar_points: int, features: dict | None = None,
                 waypoint_target: str = "driven"):
        from bevdriver import data as BD

        self.BD, self.D = BD, D
        self.history, self.lidar_points, self.features = history, lidar_points, features
        if waypoint_target not in TRAIN_TARGETS:
            raise ValueError(f"waypoint_target: expected one of {TRAIN_TARGETS}, got {waypoint_target!r}")
        self.waypoint_target = waypoint_target
        self.items: list[tuple[Path, dict, int]] = []
        episodes = BD.episodes_in(root)
        driven_by_student = {ep for ep in episodes if _student_frames(ep)}
        if driven_by_student and waypoint_target == "driven":
            raise ValueError(f"waypoint_target {waypoint_target!r}: {min(driven_by_student).name} was driven by a "
                             "student (langauto collect --student), whose own driven positions are no target: train on "
                             "--waypoint-target route, plan or mixed")
        self.target_of = {ep: ("plan" if ep in driven_by_student else "route") if waypoint_target == "mixed"
                          else waypoint_target for ep in episodes}  # episode folder -> its frames' target
        for ep_dir in episodes:
            for clip in D.read_clips(ep_dir):
                last = clip.get("shown_end", clip["end"])
                ends = list(range(clip["start"] + stride - 1, last, stride)) + [last]
                for end in ends:
                    if D.frame_dir(ep_dir, end).exists():
                        self.items.append((ep_dir, clip, end))

    def __len__(self) -> int:
        return len(self.items)

    def kinds(self) -> list[str]:
        """Each window's kind, from its last frame: end (its instruction done there), brake (moving at
        >= BRAKE_MOVING_MPS while the expert brakes or asks for under half the speed), go (standing, below
        BRAKE_MOVING_MPS, while the expert asks for 1 m/s or more: a start), turn (|y| > 1 m 2.5 s ahead),
        still (< 0.3 m in 2.5 s) or plain; turn and still by the training target."""
        out = []
        for ep_dir, clip, end in self.items:
            meas = self.D.read_measurements(self.D.frame_dir(ep_dir, end))
            last = self.D.frame_waypoints(meas, self.target_of[ep_dir])[0][-1]  # (2,) 2.5 s ahead
            moving = float(meas["speed"]) >= BRAKE_MOVING_MPS
            if end == clip["end"] and clip.get("completed", True):
                out.append("end")
            elif moving and (meas["should_brake"] or float(meas["target_speed"]) < 0.5 * float(meas["speed"])):
                out.append("brake")
            elif not moving and float(meas["target_speed"]) >= GO_TARGET_MPS:
                out.append("go")
            elif abs(float(last[1])) > 1.0:
                out.append("turn")
            else:
                out.append("still" if float(abs(last).max()) < 0.3 else "plain")
        return out

    def __getitem__(self, i: int) -> dict:
        ep_dir, clip, end = self.items[i]
        D = self.D
        steps = list(range(max(clip["start"], end - self.history + 1), end + 1))
        n, t = len(steps), self.history
        speed = torch.zeros(t)  # (T,)
        waypoints = torch.zeros(t, len(D.WAYPOINT_STEPS), 2)  # (T, 5, 2)
        wp_valid = torch.zeros(t, len(D.WAYPOINT_STEPS), dtype=torch.bool)  # (T, 5)
        brake = torch.zeros(t, dtype=torch.long)  # (T,) 1 where the expert brakes (should_brake)
        out: dict = {}
        if self.features is not None:
            feats, index = self.features[ep_dir]
            rows = torch.tensor([index[s] for s in steps])
            bev = feats[rows].float()  # (n, S, d)
            out["bev"] = torch.cat([bev, bev.new_zeros(t - n, *bev.shape[1:])])  # (T, S, d)
        for j, step in enumerate(steps):
            folder = D.frame_dir(ep_dir, step)
            with D.reading(folder):
                self._frame(folder, self.target_of[ep_dir], j, out, speed, waypoints, wp_valid, brake)
        completed = torch.zeros(t, dtype=torch.long)  # (T,)
        if end == clip["end"] and clip.get("completed", True):
            completed[n - 1] = 1
        valid = torch.arange(t) < n  # (T,)
        return {**out, "speed": speed, "waypoints": waypoints, "waypoint_valid": wp_valid, "completed": completed,
                "brake": brake, "valid": valid, "instruction": clip["text"]}

    def _frame(self, folder: Path, target: str, j: int, out: dict, speed, waypoints, wp_valid, brake) -> None:
        """Row j of a window's tensors (speed (T,), waypoints (T, 5, 2), wp_valid (T, 5), brake (T,), and the
        sensor inputs in ``out`` without cached features) from one frame folder."""
        D = self.D
        if self.features is None:
            x = self.BD.frame_inputs(D.read_frame(folder), self.lidar_points)
            for k, v in x.items():
                out.setdefault(k, torch.zeros((self.history, *v.shape), dtype=v.dtype))[j] = v
        meas = D.read_measurements(folder)
        speed[j] = meas["speed"]
        wp, ok = D.frame_waypoints(meas, target)  # (5, 2), (5,)
        waypoints[j], wp_valid[j] = torch.from_numpy(wp), torch.from_numpy(ok)
        brake[j] = int(meas["should_brake"])


def _student_frames(ep_dir: Path) -> int:
    """How many of an episode's frames a distillation student drove (0 for an expert collection)."""
    f = ep_dir / "episode.json"
    return int(D.read_json(f).get("student_frames", 0)) if f.exists() else 0


def pool_of(kinds: list[str], cfg: TrainConfig) -> list[int]:
    """The windows one epoch draws from: turn, brake and end windows repeated, all but one in
    ``still_keep`` of the still ones left out (kept ones spread evenly); plain ones once."""
    pool, still = [], 0
    for i, kind in enumerate(kinds):
        if kind == "still":
            still += 1
            if (still - 1) % cfg.still_keep == 0:
                pool.append(i)
        else:
            pool.extend([i] * {"turn": cfg.turn_repeat, "end": cfg.end_repeat, "brake": cfg.brake_repeat,
                               "go": cfg.go_repeat}.get(kind, 1))
    return pool


def order(n: int, batch_size: int, seed: int, step: int) -> list[int]:
    """The sample indices of training step ``step``: epochs of seeded permutations, batches in turn."""
    per_epoch = max(1, n // batch_size)
    epoch, k = divmod(step, per_epoch)
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(seed * 100003 + epoch))
    return perm[k * batch_size:(k + 1) * batch_size].tolist()


def _collate(items: list[dict]) -> dict:
    out = {}
    for k in items[0]:
        vals = [it[k] for it in items]
        out[k] = torch.stack(vals) if isinstance(vals[0], torch.Tensor) else vals
    return out


def paired(batch: list[int], index: list[tuple[int, int]], within: int, seed: int, step: int) -> list[int]:
    """Replace the second half of ``batch`` by a frame of the same episode at most ``within`` steps from
    each of the first half, so the temporal contrastive loss has positives in every batch (random
    frames of a large dataset almost never lie 10 frames apart)."""
    gen = torch.Generator().manual_seed(seed * 100003 + step + 7)
    half = (len(batch) + 1) // 2
    out = batch[:half]
    for i in batch[:half][: len(batch) - half]:
        d = int(torch.randint(1, within + 1, (1,), generator=gen)) * (1 if torch.rand(1, generator=gen) < 0.5 else -1)
        j = i + d if 0 <= i + d < len(index) and index[i + d][0] == index[i][0] else i - d
        out.append(j if 0 <= j < len(index) and index[j][0] == index[i][0] else i)
    return out


class _Batches(torch.utils.data.Sampler):
    """Step k's batch: ``order`` over ``pool`` (sample ids, default all), paired in time when ``index``."""

    def __init__(self, pool: list[int], cfg: TrainConfig, start: int, index: list | None = None, within: int = 10):
        self.pool, self.cfg, self.start, self.index, self.within = pool, cfg, start, index, within

    def __iter__(self):
        for step in range(self.start, self.cfg.steps):
            batch = [self.pool[i] for i in order(len(self.pool), self.cfg.batch_size, self.cfg.seed, step)]
            yield paired(batch, self.index, self.within, self.cfg.seed, step) if self.index else batch

    def __len__(self) -> int:
        return self.cfg.steps - self.start


# ------------------------------------------------------------------------------------- features
def encoder_hash(model) -> str:
    h = hashlib.sha256()
    for k, v in sorted(model.encoder.state_dict().items()):
        h.update(k.encode())
        h.update(v.detach().cpu().float().numpy().tobytes())
    return h.hexdigest()[:16]


def _cached(f: Path) -> dict | None:
    """A cache file's {"steps", "features"}, or None where it is missing or unreadable (computed again)."""
    try:
        blob = torch.load(f, weights_only=True)
    except Exception:  # missing, torn or corrupt: the cache is ours to rebuild, nothing is lost
        return None
    ok = isinstance(blob, dict) and isinstance(blob.get("features"), torch.Tensor) and isinstance(
        blob.get("steps"), list) and len(blob["steps"]) == len(blob["features"])
    return blob if ok else None


def cache_name(ep_dir: Path) -> str:
    """An episode's cache file name: its folder name and a digest of its episode.json (the same episode
    of another round's folder, or of a moved folder, finds its tokens; another one of that name does not)."""
    f = ep_dir / "episode.json"
    key = f.read_bytes() if f.exists() else str(ep_dir.resolve()).encode()
    return f"{ep_dir.name}.{hashlib.sha256(key).hexdigest()[:12]}.pt"


@torch.no_grad()
def cache_features(model, root, cache: Path, lidar_points: int, progress: bool = True) -> dict:
    """Every frame's BEV tokens from the frozen encoder, one float16 file per episode under
    ``cache/<encoder hash>/`` (computed once; a changed encoder gets a new folder), keyed by episode
    folder. ``root``: one dataset folder or several; only episodes not yet cached are encoded."""
    from bevdriver import data as BD

    folder = Path(cache) / encoder_hash(model)
    folder.mkdir(parents=True, exist_ok=True)
    model.encoder.eval()
    out = {}
    episodes = BD.episodes_in(root)
    bar = _bar(len(episodes), "caching BEV features", progress)
    for ep_dir in episodes:
        f = folder / cache_name(ep_dir)
        blob = _cached(f)
        if blob is None:
            steps = sorted(int(p.name) for p in (ep_dir / D.FRAMES_DIR).iterdir() if p.name.isdigit())
            feats = []
            for i in range(0, len(steps), 16):
                xs = [BD.frame_inputs(D.read_frame(D.frame_dir(ep_dir, s)), lidar_points) for s in steps[i:i + 16]]
                rgb = torch.stack([x["rgb"] for x in xs])  # (b, 4, 3, H, W)
                lidar = torch.stack([x["lidar"] for x in xs])  # (b, P, 4)
                feats.append(model.encoder(rgb, lidar).half())  # (b, S, d)
            blob = {"steps": steps, "features": torch.cat(feats)}
            tmp = f.with_suffix(".tmp")
            torch.save(blob, tmp)
            tmp.replace(f)
        out[ep_dir] = (blob["features"], {s: i for i, s in enumerate(blob["steps"])})
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return out


def _same_run(old: dict, stamp: dict, from_init: bool) -> bool:
    """Whether a run folder's run.json is this run's: the same data and --init, and a config that agrees on
    every setting its stage reads (``read_settings``; one written before a default it never reads changed)."""
    try:
        old_cfg = TrainConfig.from_dict(old.get("config", {}))
    except (ValueError, TypeError):
        return False
    new_cfg = TrainConfig.from_dict(stamp["config"])
    return ({k: v for k, v in old.items() if k != "config"} == {k: v for k, v in stamp.items() if k != "config"}
            and old_cfg.read_settings(from_init) == new_cfg.read_settings(from_init))


def _log_step(line: str, k: int, last: bool) -> float:
    """The step of line ``k`` of train_log.jsonl (inf for a last line torn by a kill, so it is dropped)."""
    try:
        row = json.loads(line)
    except json.JSONDecodeError:
        if last:
            return math.inf
        raise ValueError(f"line {k}: not JSON: {line[:60]!r}") from None
    if not isinstance(row, dict) or isinstance(row.get("step"), bool) or not isinstance(row.get("step"), int):
        raise ValueError(f"line {k}: expected {{\"step\": int, ...}}, got {line[:60]!r}")
    return row["step"]


# ------------------------------------------------------------------------------------------ train
def lr_at(step: int, cfg: TrainConfig, peak: float) -> float:
    """Linear warm-up from warmup_lr to ``peak``, then cosine down to min_lr (scaled for other peaks)."""
    if step < cfg.warmup_steps:
        return cfg.warmup_lr + (peak - cfg.warmup_lr) * step / cfg.warmup_steps
    floor = cfg.min_lr * peak / cfg.lr
    t = (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps)
    return floor + 0.5 * (peak - floor) * (1 + math.cos(math.pi * min(1.0, t)))


def build(cfg: TrainConfig, init: str | None):
    """(model, pretrain heads or None, optimiser, the param groups' peak lrs, the --init checkpoint's meta or {})."""
    from bevdriver.checkpoint import load_checkpoint
    from bevdriver.config import PRESETS
    from bevdriver.model import BEVDriver
    from bevdriver.pretrain_heads import PretrainHeads

    meta: dict = {}
    if init:
        model, meta = load_checkpoint(init)
    else:
        mcfg = PRESETS[cfg.preset]
        if cfg.llm_path:
            mcfg = dataclasses.replace(mcfg, llm=dataclasses.replace(mcfg.llm, path=str(Path(cfg.llm_path).resolve())))
        if cfg.road_weight:
            mcfg = dataclasses.replace(mcfg, pretrain=dataclasses.replace(mcfg.pretrain, w_road=cfg.road_weight))
        model = BEVDriver(mcfg)
    if cfg.stage == "encoder":  # from a preset or --init: this run's lane weight (a pre-training head, built below)
        model.cfg = dataclasses.replace(model.cfg, pretrain=dataclasses.replace(model.cfg.pretrain, w_lane=cfg.lane_weight))
    if cfg.stage != "encoder" and (cfg.speed_input == "on") != model.cfg.heads.speed_input:
        # a new waypoint head that reads the speed or not (one trained on the other cannot just be switched over)
        from bevdriver.heads import WaypointGRU

        hc = dataclasses.replace(model.cfg.heads, speed_input=cfg.speed_input == "on", speed_prior=False)
        model.cfg = dataclasses.replace(model.cfg, heads=hc)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed + 4)
            model.waypoint_head = WaypointGRU(model.waypoint_head.init.in_features - 1, hc.gru_hidden, hc.waypoints,
                                              speed_input=hc.speed_input)
    if cfg.stage != "encoder" and cfg.waypoint_prior == "speed" and not model.cfg.heads.speed_prior:
        # the head (untrained after stage 1) is switched over here; the checkpoint's config keeps it
        model.cfg = dataclasses.replace(model.cfg, heads=dataclasses.replace(model.cfg.heads, speed_prior=True))
        model.waypoint_head.use_speed_prior()
    if cfg.stage != "encoder" and cfg.brake_weight > 0:  # the brake flag, added to a model without one
        model.cfg = dataclasses.replace(model.cfg, heads=dataclasses.replace(model.cfg.heads, brake=True,
                                                                             w_brake=cfg.brake_weight))
        if model.brake_head is None:
            model.add_brake_head()
    if cfg.stage != "encoder" and cfg.llm_train == "frozen" and model.cfg.llm.lora:
        model.remove_lora()  # LMDrive's frozen LLM: the base model, no adapters (the checkpoint's config says so)
    heads = None
    if cfg.stage == "encoder":
        model.set_trainable(encoder=True, qformer=False, llm="frozen", heads=False)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed)
            heads = PretrainHeads(model.cfg.encoder, model.cfg.pretrain, model.encoder.front_channels)
        backbone = [p for n, p in model.encoder.named_parameters() if n.startswith(("image.", "lidar."))]
        rest = [p for n, p in model.encoder.named_parameters() if not n.startswith(("image.", "lidar."))]
        groups = [{"params": backbone, "peak": cfg.backbone_lr}, {"params": rest + list(heads.parameters()),
                                                                  "peak": cfg.encoder_lr}]
        wd = cfg.encoder_weight_decay
    else:
        if cfg.brake_only:
            model.set_trainable(encoder=False, qformer=False, llm="frozen", heads=False, brake=True)
        else:
            model.set_trainable(encoder=cfg.stage == "end_to_end", qformer=True if cfg.qformer == "all" else "query",
                                llm=cfg.llm_train, heads=True)
        groups = [{"params": [p for p in model.parameters() if p.requires_grad], "peak": cfg.lr}]
        wd = cfg.weight_decay
    opt = torch.optim.AdamW([{"params": g["params"], "lr": g["peak"]} for g in groups], weight_decay=wd)
    return model, heads, opt, [g["peak"] for g in groups], meta


def loss_of(cfg: TrainConfig, model, heads, batch: dict) -> tuple[torch.Tensor, dict]:
    from bevdriver.pretrain_heads import pretrain_loss

    if cfg.stage == "encoder":
        tokens, aux = model.encoder(batch["rgb"], batch["lidar"], return_aux=True)  # (B, S, d)
        out = heads(tokens, aux)
        targets = {"detection": batch["detection"], "light": batch["light_state"], "road": batch["road"],
                   "seg": batch["semantic"].long(), "episode": batch["episode"], "frame": batch["frame"],
                   "lane": batch["lane"]}
        if model.cfg.pretrain.w_lane > 0 and not torch.isfinite(batch["lane"]).all():
            raise ValueError("lane_weight: the dataset has no route_offset_m / route_heading_rad (recorded before "
                             "format 3): collect it again, or train without the lane loss")
        return pretrain_loss(out, targets, model.cfg.pretrain)
    valid = batch["valid"]
    if "bev" in batch:
        out = model.forward_bev(batch["bev"], batch["speed"], batch["instruction"], valid)
    else:
        out = model(batch["rgb"], batch["lidar"], batch["speed"], batch["instruction"], valid)
    wmask = valid[..., None] & batch["waypoint_valid"]  # (B, T, 5)
    brake = batch["brake"].masked_fill(batch["speed"] < BRAKE_MOVING_MPS, -100)  # (B, T) standing frames: no target
    total, parts = model.loss(out, batch["waypoints"], batch["completed"], valid, wmask.all(-1), cfg.lateral_loss,
                               cfg.longitudinal_loss, brake)
    return total, parts


def train(cfg: TrainConfig, data: Path, out: Path, init: str | None = None, progress: bool = True,
          stop_after: int | None = None, cache: Path | None = None) -> Path | None:
    """Run (or resume) one stage into ``out``; returns the checkpoint folder it writes at the end.
    ``data``: one dataset folder or several (the earlier rounds' and a distillation round's).
    ``stop_after``: stop (as a kill would, right after saving) at that step; returns None. ``cache``:
    where stage 2 caches the frozen encoder's tokens (default OUT/features; the folder of an earlier
    run on the same data serves, as the cache is keyed by the encoder's weights)."""
    from bevdriver.checkpoint import save_checkpoint
    from bevdriver.data import FrameDataset
    from langauto.control import PIDConfig

    torch.set_num_threads(cfg.threads)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: exists and is not a folder (--out is the run folder)")
    if cache is not None and cfg.stage != "pipeline":
        raise ValueError(f"a feature cache is for the pipeline stage (frozen encoder), not {cfg.stage}")
    out.mkdir(parents=True, exist_ok=True)
    from bevdriver.data import roots_of

    roots = roots_of(data)
    resolved = [str(r.resolve()) for r in roots]
    stamp = {"config": dataclasses.asdict(cfg), "data": resolved[0] if len(roots) == 1 else resolved, "init": init or ""}
    run_file = out / "run.json"
    if run_file.exists() and not _same_run(D.read_json(run_file), stamp, bool(init)):
        raise ValueError(f"{out} holds a run of another configuration: use a new --out folder")
    run_file.write_text(json.dumps(stamp, indent=1))
    t_run = time.perf_counter()
    torch.manual_seed(cfg.seed)
    model, heads, opt, peaks, init_meta = build(cfg, init)
    rigs = {r: D.dataset_rig(r) for r in roots}  # the checkpoint names the rig its data was rendered with
    if len(set(rigs.values())) > 1:
        raise ValueError(f"--data: folders rendered with several rigs ({', '.join(f'{r}: {g}' for r, g in rigs.items())})")
    rig = rigs[roots[0]]
    if init and init_meta.get("rig", "default") != rig:
        raise ValueError(f"{data} was rendered with the {rig!r} rig, --init {init} trained on the "
                         f"{init_meta.get('rig', 'default')!r} rig: train on data of one rig")
    start = 0
    state_file = out / "state.pt"
    if state_file.exists():  # resume after a kill (an unreadable state.pt: delete it to start over)
        with D.reading(state_file):
            state = torch.load(state_file, map_location="cpu", weights_only=False)
            model.load_state_dict(state["model"])
            if heads is not None:
                heads.load_state_dict(state["heads"])
            opt.load_state_dict(state["opt"])
            torch.set_rng_state(state["rng"])  # dropout continues as if never stopped
            start = state["step"]
    log_file = out / "train_log.jsonl"
    with D.reading(log_file):  # the last line may be torn by a kill: it goes with the steps after the state
        lines = [x for x in (log_file.read_text().splitlines() if log_file.exists() else []) if x.strip()]
        kept = [x for k, x in enumerate(lines, 1) if _log_step(x, k, k == len(lines)) <= start]
    log_file.write_text("".join(x + "\n" for x in kept))
    wall_before_s = float(json.loads(kept[-1]).get("wall_s", 0.0)) if kept else 0.0  # the killed runs' time
    if cfg.stage == "encoder":
        if len(roots) > 1:
            raise ValueError("stage 1 (the encoder) trains on one dataset folder")
        dataset = FrameDataset(data if isinstance(data, (str, Path)) else roots[0], cfg.lidar_points)
    elif cfg.stage == "pipeline":
        feats = cache_features(model, roots, Path(cache) if cache else out / "features", cfg.lidar_points, progress)
        dataset = WindowDataset(roots, cfg.history, cfg.clip_stride, cfg.lidar_points, feats, cfg.waypoint_target)
    else:
        dataset = WindowDataset(roots, cfg.history, cfg.clip_stride, cfg.lidar_points,
                                waypoint_target=cfg.waypoint_target)
    pool = list(range(len(dataset))) if cfg.stage == "encoder" else pool_of(dataset.kinds(), cfg)
    if len(pool) < cfg.batch_size:
        raise ValueError(f"{', '.join(map(str, roots))}: {len(pool)} training samples, fewer than one batch of {cfg.batch_size}")
    model.train()
    if heads is not None:
        heads.train()
    pairs = (dataset.index, model.cfg.pretrain.contrast_pos_frames) if cfg.stage == "encoder" else (None, 10)
    loader = DataLoader(dataset, batch_sampler=_Batches(pool, cfg, start, *pairs), collate_fn=_collate,
                        num_workers=cfg.workers if cfg.stage != "pipeline" else 0,
                        worker_init_fn=_single_thread, generator=torch.Generator().manual_seed(cfg.seed))
    bar = _bar(cfg.steps, f"{cfg.stage}", progress, initial=start)
    trainable = [p for g in opt.param_groups for p in g["params"]]
    step, t_wait, t_last = start, 0.0, time.perf_counter()
    t_fetch = time.perf_counter()
    with log_file.open("a") as log:
        for batch in loader:
            t_wait += time.perf_counter() - t_fetch
            for g, peak in zip(opt.param_groups, peaks):
                g["lr"] = lr_at(step, cfg, peak)
            loss, parts = loss_of(cfg, model, heads, batch)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(trainable, cfg.grad_clip)
            opt.step()
            step += 1
            if step % cfg.log_every == 0 or step == cfg.steps:
                now = time.perf_counter()
                n = cfg.log_every if step % cfg.log_every == 0 else step % cfg.log_every
                log.write(json.dumps({"step": step, "loss": round(loss.item(), 5),
                                      **{k: round(v, 5) for k, v in parts.items()},
                                      "lr": opt.param_groups[-1]["lr"],
                                      "samples_per_s": round(n * cfg.batch_size / (now - t_last), 2),
                                      "loader_wait_s": round(t_wait, 3),
                                      "wall_s": round(wall_before_s + now - t_run, 1)}) + "\n")
                log.flush()
                t_last, t_wait = now, 0.0
            if step % cfg.save_every == 0 or step == cfg.steps or step == stop_after:
                _save_state(state_file, model, heads, opt, step)
            if step == stop_after:
                return None
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(f"loss {loss.item():.3f}")
            t_fetch = time.perf_counter()
    if bar is not None:
        bar.close()
    plot_log(log_file, out / "loss.png")
    if cfg.stage != "encoder":  # the closed loop keeps the window it was trained on (LLM positions seen)
        model.cfg = dataclasses.replace(model.cfg, history=cfg.history)
    pid = PIDConfig.from_dict(init_meta.get("pid", {}))
    cap_mps = pid.max_speed_mps if cfg.stage == "encoder" else cfg.max_speed_mps or pid.max_speed_mps
    pid = dataclasses.replace(pid, max_speed_mps=cap_mps,  # --init's settings kept; stage 1 writes no cap
                              brake_flag_min_speed_mps=BRAKE_MOVING_MPS)
    extra = {"trained": {"stage": cfg.stage, "steps": cfg.steps, "data": stamp["data"]}, "rig": rig}
    if model.safety_head is not None and cfg.stage == "pipeline" and "safety" in init_meta:
        extra["safety"] = init_meta["safety"]  # the encoder stayed frozen: the safety heads still read it
    elif model.safety_head is not None:  # the encoder moved (or no rule came with it): fit them again
        model.safety_head = None
        model.cfg = dataclasses.replace(model.cfg, heads=dataclasses.replace(model.cfg.heads, safety=False))
    ckpt = save_checkpoint(model, out / "checkpoint", cfg.lidar_points, pid=pid, extra=extra)
    return ckpt


def _save_state(path: Path, model, heads, opt, step: int) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save({"model": model.state_dict(), "heads": heads.state_dict() if heads is not None else None,
                "opt": opt.state_dict(), "step": step, "rng": torch.get_rng_state()}, tmp)
    tmp.replace(path)


def _single_thread(_worker: int) -> None:
    torch.set_num_threads(1)


class PartsMean:
    """The loss parts averaged over each logging window: ``add`` returns their means on every
    ``every``-th step and on the last one, else None."""

    def __init__(self, every: int, steps: int):
        self.every, self.steps, self.sums = every, steps, {}

    def add(self, step: int, parts: dict[str, float]) -> dict[str, float] | None:
        for k, v in parts.items():
            self.sums[k] = self.sums.get(k, 0.0) + v
        if step % self.every and step != self.steps:
            return None
        n = step % self.every or self.every
        means, self.sums = {k: v / n for k, v in self.sums.items()}, {}
        return means


def _bar(total: int, desc: str, on: bool, initial: int = 0):
    if not on:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit="step")


def plot_log(log_file: Path, png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [json.loads(x) for x in log_file.read_text().splitlines() if x.strip()]
    if not rows:
        return
    keys = [k for k in rows[0] if k not in ("step", "lr", "samples_per_s", "loader_wait_s")]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for k in keys:
        ax.plot([r["step"] for r in rows], [r.get(k, float("nan")) for r in rows], label=k)
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    ax.set_yscale("log")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    from langauto.errors import guarded

    return guarded(_main, argv)


def _main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="python -m bevdriver.train", description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("stage", choices=STAGES)
    p.add_argument("--data", required=True, nargs="+", help="a dataset folder written by langauto collect "
                   "(stages 2-3: several, e.g. the expert's collection and distillation rounds)")
    p.add_argument("--out", required=True, help="the run folder (resumes what is there)")
    p.add_argument("--init", help="a checkpoint folder to start from (stages 2 and 3: stage 1's checkpoint)")
    add_flags(p, TrainConfig, skip=("stage",))  # bool fields are switches: --brake-only
    p.add_argument("--cache", help="stage 2: where the frozen encoder's tokens are cached (default OUT/features; "
                                   "an earlier stage-2 run's folder on the same data and encoder serves)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    a = p.parse_args(argv)
    values = flag_values(a, TrainConfig, skip=("stage",))
    cfg = TrainConfig(stage=a.stage, **values)
    print(train(cfg, [Path(d) for d in a.data] if len(a.data) > 1 else Path(a.data[0]), Path(a.out), a.init, progress=not a.quiet, cache=a.cache))
    return 0


if __name__ == "__main__":
    sys.exit(main())
