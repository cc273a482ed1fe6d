"""BEVDriver: BEV encoder -> instruction-aware Q-Former -> LLM (LoRA) -> waypoint and completion heads.

LMDrive's layout. Each frame's BEV tokens go through the Q-Former (conditioned on the instruction)
giving Q query tokens, projected to the LLM width. The LLM reads
``[instruction tokens (its own embedding, left-padded); frame 1's Q tokens; ...; frame T's]``; its
causal hidden state at each frame's last visual token (which sees the instruction, that frame and
the earlier ones only) feeds the heads, so a clip of T frames gives T predictions.

Training (``forward`` or, from cached BEV tokens, ``forward_bev``; then ``loss``): clips padded at the
END to a common T, ``frame_mask`` True on real frames. Closed loop (``new_episode`` + ``step``): a history of up to ``cfg.history`` frames keeps
each frame's BEV tokens and projected Q-Former output, so a step encodes only the new frame; the LLM
is re-run over the whole history each step (no KV cache: once the 40-frame window slides, every
position changes). On a new instruction text, ``cfg.on_new_instruction`` = ``reset`` empties the
history (as ClipDataset's clips, which never show frames from before their instruction), ``requery``
keeps the BEV tokens and re-runs the Q-Former on them with the new text in one batch.
"""

from __future__ import annotations

import dataclasses

import time
from collections import deque
from typing import NamedTuple

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from bevdriver.config import CAMERAS, TINY, BEVDriverConfig
from bevdriver.encoder import BEVEncoder
from bevdriver.heads import FlagHead, WaypointGRU
from bevdriver.llm import decoder_of, load_llm
from bevdriver.qformer import BEVQFormer
from bevdriver.safety import SafetyHeads, p_offroad


class BEVDriver(nn.Module):
    def __init__(self, cfg: BEVDriverConfig = TINY):
        super().__init__()
        self.cfg = cfg
        # the same parameters for the same cfg.seed, whatever came before; one seed per part, so that how
        # one part is made (the LLM built at random or read from a folder) does not change another's init
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed)
            self.encoder = BEVEncoder(cfg.encoder)
            torch.manual_seed(cfg.seed + 1)
            self.qformer = BEVQFormer(cfg.qformer, cfg.encoder.d_model)
            torch.manual_seed(cfg.seed + 2)
            self.llm, self.tokenizer = load_llm(cfg.llm, lora_seed=cfg.seed + 3)
            d_llm = decoder_of(self.llm).config.hidden_size
            torch.manual_seed(cfg.seed + 4)
            self.proj = nn.Linear(cfg.qformer.hidden, d_llm)
            self.waypoint_head = WaypointGRU(d_llm, cfg.heads.gru_hidden, cfg.heads.waypoints, cfg.heads.speed_prior,
                                             speed_input=cfg.heads.speed_input)
            self.completion_head = FlagHead(d_llm, cfg.heads.completion_hidden)
        self.brake_head: FlagHead | None = None
        if cfg.heads.brake:
            self.add_brake_head()
        self.safety_head: SafetyHeads | None = None
        if cfg.heads.safety:
            self.add_safety_heads()
        self.freeze_encoder = False
        self._frozen: list[nn.Module] = []  # kept in eval mode by train()
        self.new_episode()

    def add_brake_head(self) -> None:
        """The optional brake flag (``cfg.heads.brake``), initialised from its own seed: the same
        parameters whether the model was built with it or it is added to a trained one."""
        d_llm = decoder_of(self.llm).config.hidden_size
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.cfg.seed + 5)
            self.brake_head = FlagHead(d_llm, self.cfg.heads.completion_hidden).to(self.device)

    def add_safety_heads(self) -> None:
        """InterFuser's perception heads for the safety layer (``cfg.heads.safety``, bevdriver.safety), from
        their own seed: the same parameters whether built with the model or added to a trained one."""
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.cfg.seed + 6)
            self.safety_head = SafetyHeads(self.cfg.encoder).to(self.device)

    # ---- training ---------------------------------------------------------------------------------
    def set_trainable(self, encoder: bool = False, qformer: bool | str = True, llm: str = "lora", heads: bool = True,
                      brake: bool | None = None):
        """Stage 2 (the paper's primary setup) is the default: frozen encoder (no graph), Q-Former +
        projection, LoRA adapters and heads trained; frozen parts stay in eval mode under ``train()``.
        ``encoder=True``: end to end (stage 3). ``qformer``: True (all) | "query" (queries, cross-attention
        and the query feed-forward; the text side stays MiniLM's, so a checkpoint need not store it) | False.
        ``llm``: lora (adapters only) | full | frozen. ``brake``: the brake flag (default: as ``heads``)."""
        brake = heads if brake is None else brake
        if llm not in ("lora", "full", "frozen"):
            raise ValueError(f"llm: {llm!r} is not lora, full or frozen")
        self.freeze_encoder = not encoder
        self._frozen = [m for m, on in ((self.encoder, encoder), (self.qformer, bool(qformer)), (self.llm, llm != "frozen"),
                                        (self.waypoint_head, heads), (self.completion_head, heads),
                                        (self.brake_head, brake), (self.safety_head, False)) if not on and m is not None]
        self.encoder.requires_grad_(encoder)
        for name, p in self.qformer.named_parameters():  # "query": the query side only, MiniLM's text side kept
            p.requires_grad_(qformer is True or (qformer == "query" and any(
                key in name for key in ("queries", "crossattention", "_query"))))
        self.proj.requires_grad_(bool(qformer))
        for name, p in self.llm.named_parameters():
            p.requires_grad_(llm == "full" or (llm == "lora" and "lora_" in name))
        self.waypoint_head.requires_grad_(heads)
        self.completion_head.requires_grad_(heads)
        if self.brake_head is not None:
            self.brake_head.requires_grad_(brake)
        if self.safety_head is not None:  # fitted on its own (bevdriver.train_safety), never by these stages
            self.safety_head.requires_grad_(False)
        return self.train(self.training)

    def train(self, mode: bool = True):
        """As nn.Module.train, but frozen parts stay in eval mode (no dropout, fixed BatchNorm statistics)."""
        super().train(mode)
        for m in self._frozen:
            m.eval()
        return self

    @property
    def device(self) -> torch.device:
        return next(self.encoder.parameters()).device  # (proj may be a quantized module, without .weight)

    def encode(self, rgb: torch.Tensor, lidar: torch.Tensor) -> torch.Tensor:
        """rgb (N, 4, 3, H, W) uint8, lidar (N, P, 4) -> BEV tokens (N, G*G + 2, d_enc)."""
        with torch.set_grad_enabled(torch.is_grad_enabled() and not self.freeze_encoder):
            return self.encoder(rgb, lidar)

    def llm_text(self, instructions: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """Instructions -> LLM token embeddings (B, L, D) and mask (B, L), left-padded, ``<s>`` first."""
        enc = self.tokenizer(list(instructions), padding=True, truncation=True,
                             max_length=self.cfg.llm.max_text_tokens, return_tensors="pt")
        ids, mask = enc["input_ids"].to(self.device), enc["attention_mask"].to(self.device)  # (B, L)
        return decoder_of(self.llm).get_input_embeddings()(ids), mask  # (B, L, D), (B, L)

    def llm_frames(self, text: torch.Tensor, text_mask: torch.Tensor, vis: torch.Tensor) -> torch.Tensor:
        """text (B, L, D), text_mask (B, L), vis (B, T, Q, D) -> hidden state at each frame's last token (B, T, D)."""
        b, t, q, _ = vis.shape
        x = torch.cat([text, vis.flatten(1, 2).to(text.dtype)], dim=1)  # (B, L + T*Q, D)
        mask = torch.cat([text_mask, text_mask.new_ones(b, t * q)], dim=1)  # (B, L + T*Q)
        pos = (mask.cumsum(1) - 1).clamp(min=0)  # (B, L + T*Q) positions from the first real token
        h = decoder_of(self.llm)(inputs_embeds=x, attention_mask=mask, position_ids=pos,
                                 use_cache=False).last_hidden_state  # (B, L + T*Q, D)
        last = text.shape[1] + torch.arange(1, t + 1, device=h.device) * q - 1  # (T,)
        return h[:, last].float()  # (B, T, D)

    def heads(self, h: torch.Tensor, speed: torch.Tensor, vis: torch.Tensor) -> dict:
        """h (B, T, D), speed (B, T), vis (B, T, Q, D) each frame's projected queries -> waypoints
        (B, T, K, 2), completion_logits (B, T, 2) and, with the brake flag, brake_logits (B, T, 2): the
        flag reads each frame's own queries (mean), not the history (standing still in the history
        would otherwise say "keep braking": seen with the flag on the LLM state, which never started)."""
        b, t, d = h.shape
        wp = self.waypoint_head(h.reshape(b * t, d), speed.reshape(b * t))  # (B*T, K, 2)
        logits = self.completion_head(h.reshape(b * t, d))  # (B*T, 2)
        out = {"waypoints": wp.view(b, t, -1, 2), "completion_logits": logits.view(b, t, 2)}
        if self.brake_head is not None:
            out["brake_logits"] = self.brake_head(vis.mean(2).reshape(b * t, -1)).view(b, t, 2)  # (B, T, 2)
        return out

    def forward(self, rgb: torch.Tensor, lidar: torch.Tensor, speed: torch.Tensor, instructions: list[str],
                frame_mask: torch.Tensor | None = None) -> dict:
        """rgb (B, T, 4, 3, H, W) uint8 (front, left, right, rear), lidar (B, T, P, 4) float32 ego frame,
        speed (B, T) m/s, one instruction per clip, frame_mask (B, T) bool (clips padded at the end) ->
        {'waypoints': (B, T, 5, 2) ego frame m, 'completion_logits': (B, T, 2)} (+ 'brake_logits' (B, T, 2)
        with the brake flag). Padded frames are not encoded; their outputs are meaningless."""
        dev = self.device
        b, t = rgb.shape[:2]
        fm = torch.ones(b, t, dtype=torch.bool) if frame_mask is None else frame_mask.bool()  # (B, T)
        valid = fm.to(dev).flatten()  # (B*T,)
        tokens = self.encode(rgb.to(dev).flatten(0, 1)[valid], lidar.to(dev).flatten(0, 1)[valid])  # (V, S, d_enc)
        bev = tokens.new_zeros(b * t, *tokens.shape[1:])  # (B*T, S, d_enc)
        bev[valid] = tokens
        return self.forward_bev(bev.view(b, t, *tokens.shape[1:]), speed, instructions, fm)

    def forward_bev(self, bev: torch.Tensor, speed: torch.Tensor, instructions: list[str],
                    frame_mask: torch.Tensor | None = None) -> dict:
        """As ``forward`` from BEV tokens already encoded (e.g. cached from a frozen encoder):
        bev (B, T, S, d_enc) any float dtype, speed (B, T), instructions, frame_mask (B, T)."""
        dev = self.device
        b, t = bev.shape[:2]
        fm = torch.ones(b, t, dtype=torch.bool) if frame_mask is None else frame_mask.bool()  # (B, T)
        valid = fm.to(dev).flatten()  # (B*T,)
        tokens = bev.to(dev).flatten(0, 1)[valid].float()  # (V, S, d_enc)
        clip = torch.arange(b, device=dev).repeat_interleave(t)[valid]  # (V,) clip of each valid frame
        ids, mask = self.qformer.tokenize(instructions, dev)  # (B, Lq)
        qo = self.proj(self.qformer(tokens, ids[clip], mask[clip]))  # (V, Q, D)
        vis = qo.new_zeros(b * t, *qo.shape[1:])  # (B*T, Q, D)
        vis[valid] = qo
        text, text_mask = self.llm_text(instructions)  # (B, L, D), (B, L)
        vis = vis.view(b, t, *qo.shape[1:])  # (B, T, Q, D)
        h = self.llm_frames(text, text_mask, vis)  # (B, T, D)
        return self.heads(h, speed.to(dev).float(), vis)

    def loss(self, out: dict, waypoints: torch.Tensor, completed: torch.Tensor,
             frame_mask: torch.Tensor | None = None, waypoint_mask: torch.Tensor | None = None,
             lateral: str = "l1", longitudinal: str = "l1", brake: torch.Tensor | None = None
             ) -> tuple[torch.Tensor, dict]:
        """L1(waypoints) + w * CE(completion) over real frames; ``lateral="l2"``: the lateral (y) error
        squared instead (the mean rather than the median of an uncertain turn: L1 left y at 0);
        ``longitudinal="l2"`` the same for x (an uncertain start from standstill: L1 kept it standing).
        waypoints: (B, T, 5, 2) per-frame targets (``waypoint_mask`` (B, T) says which exist, default
        ``frame_mask``) or (B, 5, 2) = the targets of each clip's last real frame (ClipDataset's).
        completed: (B, T) long, 1 where the instruction is done. brake: (B, T) long, 1 where the expert
        brakes, -100 where not scored (with the brake flag: + ``w_brake`` * CE(brake) over real frames)."""
        pred, logits = out["waypoints"], out["completion_logits"]  # (B, T, K, 2), (B, T, 2)
        b, t = logits.shape[:2]
        fm = (torch.ones(b, t, dtype=torch.bool) if frame_mask is None else frame_mask.bool()).to(pred.device)  # (B, T)
        waypoints = waypoints.to(pred.device).float()  # (B, T, K, 2) or (B, K, 2)
        def err(d: torch.Tensor) -> torch.Tensor:  # (..., K, 2) -> (..., K, 2) elementwise
            x = d[..., 0].abs() if longitudinal == "l1" else d[..., 0] ** 2
            return torch.stack([x, d[..., 1].abs() if lateral == "l1" else d[..., 1] ** 2], -1)

        if waypoints.dim() == 3:
            last = fm.sum(1) - 1  # (B,)
            l1 = err(pred[torch.arange(b, device=pred.device), last] - waypoints).mean()
        else:
            wm = (fm if waypoint_mask is None else waypoint_mask.bool().to(pred.device)).float()  # (B, T)
            l1 = (err(pred - waypoints).mean((-1, -2)) * wm).sum() / wm.sum().clamp(min=1)
        ce = F.cross_entropy(logits[fm], completed.to(pred.device).long()[fm])  # over the (F, 2) real frames
        total = l1 + self.cfg.heads.w_completion * ce
        parts = {"waypoints_l1": l1.item(), "completion_ce": ce.item()}
        if "brake_logits" in out and brake is not None:
            target = brake.to(pred.device).long()[fm]  # (F,) real frames; -100 (a standing frame in training): ignored
            if bool((target >= 0).any()):
                ce_brake = F.cross_entropy(out["brake_logits"][fm], target, ignore_index=-100)
                total = total + self.cfg.heads.w_brake * ce_brake
                parts["brake_ce"] = ce_brake.item()
            else:  # nothing scored: a zero that keeps the graph (fitting the flag alone, nothing else has a gradient)
                total = total + 0.0 * out["brake_logits"].sum()
        return total, parts

    # ---- closed loop ------------------------------------------------------------------------------
    def merge_lora(self) -> bool:
        """For inference only: fold the LoRA adapters into the LLM's weights (peft's ``merge_and_unload``),
        one matrix product per layer instead of three; the waypoints agree with the adapters' to float
        rounding. Returns whether there was anything to merge. The model cannot be trained on after it."""
        if not hasattr(self.llm, "merge_and_unload"):
            return False
        self.llm = self.llm.merge_and_unload()
        return True

    def remove_lora(self) -> None:
        """Take the LoRA adapters out, unmerged (peft's ``unload``): the base LLM, frozen for good (LMDrive's
        layout); the config's ``llm.lora`` becomes False, so the checkpoint is rebuilt without them."""
        if hasattr(self.llm, "unload"):
            self.llm = self.llm.unload()
        self.cfg = dataclasses.replace(self.cfg, llm=dataclasses.replace(self.cfg.llm, lora=False))

    def new_episode(self) -> None:
        """Forget the history (and switch to eval mode: ``step`` is inference)."""
        self.eval()
        self._frames: deque = deque(maxlen=self.cfg.history)  # (bev (1, S, d_enc), vis (Q, D)) per frame
        self._instruction: str | None = None
        self._text: tuple | None = None  # (q_ids, q_mask, llm_text, llm_mask) of the current instruction

    def forget_frames(self) -> None:
        """Drop the frames of the history, keep the instruction (LMDrive's reset when the completion flag fires)."""
        self._frames.clear()

    @torch.inference_mode()
    def step(self, cameras, lidar, speed_mps: float, instruction: str, timings: dict | None = None
             ) -> "StepOutput":
        """One closed-loop step. cameras: (4, H, W, 3) uint8 (front, left, right, rear; numpy or tensor) or a
        dict name -> (H, W, 3) (``Observation.cameras``); lidar (P, 4) float32 ego frame; speed m/s.
        Returns StepOutput(waypoints (5, 2) float32 ego frame m, p_done = P(instruction completed),
        p_brake = P(brake now), None without the brake flag, perception: the safety heads' view of the new
        frame, None without them). ``timings``,
        when given, receives the seconds spent in encoder / qformer / llm / heads."""
        tick = time.perf_counter()
        dev = self.device
        if isinstance(cameras, dict):
            cameras = np.stack([np.asarray(cameras[c]) for c in CAMERAS])  # (4, H, W, 3)
        cams = torch.as_tensor(cameras)  # (4, H, W, 3) uint8
        if cams.dim() != 4 or cams.shape[0] != len(CAMERAS) or cams.shape[-1] != 3:
            raise ValueError(f"cameras: expected (4, H, W, 3) uint8, got {tuple(cams.shape)}")
        rgb = cams.to(dev).permute(0, 3, 1, 2)[None]  # (1, 4, 3, H, W)
        pts = torch.as_tensor(np.asarray(lidar, dtype=np.float32)).to(dev)[None]  # (1, P, 4)
        bev = self.encoder(rgb, pts)  # (1, S, d_enc)
        seen = None
        if self.safety_head is not None:
            s = self.safety_head(bev)
            seen = Perception(s["detection"][0].cpu().numpy(),  # (20, 20, 7)
                              torch.softmax(s["light_logits"][0], -1).cpu().numpy(),  # (4,)
                              float(torch.sigmoid(s["junction_logit"][0])),
                              p_offroad(s["road_logits"])[0].cpu().numpy())  # (20, 20)
        t_enc = time.perf_counter()
        if instruction != self._instruction:
            self._new_instruction(instruction)
        q_ids, q_mask, text, text_mask = self._text
        self._frames.append((bev, self.proj(self.qformer(bev, q_ids, q_mask))[0]))  # vis (Q, D)
        t_q = time.perf_counter()
        vis = torch.stack([v for _, v in self._frames])[None]  # (1, T, Q, D)
        h = self.llm_frames(text, text_mask, vis)[:, -1:]  # (1, 1, D)
        t_llm = time.perf_counter()
        speed = torch.tensor([[float(speed_mps)]], device=dev)  # (1, 1)
        out = self.heads(h, speed, vis[:, -1:])  # vis (1, 1, Q, D): the new frame's queries
        wp = out["waypoints"][0, 0].cpu().numpy().astype(np.float32)  # (5, 2)
        p_done = float(torch.softmax(out["completion_logits"][0, 0], -1)[1])
        p_brake = float(torch.softmax(out["brake_logits"][0, 0], -1)[1]) if "brake_logits" in out else None
        if timings is not None:
            for k, v in (("encoder", t_enc - tick), ("qformer", t_q - t_enc), ("llm", t_llm - t_q),
                         ("heads", time.perf_counter() - t_llm)):
                timings[k] = timings.get(k, 0.0) + v
        return StepOutput(wp, p_done, p_brake, seen)

    def _new_instruction(self, instruction: str) -> None:
        q_ids, q_mask = self.qformer.tokenize([instruction], self.device)  # (1, Lq)
        self._text = (q_ids, q_mask, *self.llm_text([instruction]))
        self._instruction = instruction
        if self.cfg.on_new_instruction == "reset":
            self._frames.clear()
        elif self._frames:  # requery: the kept BEV tokens, read again with the new text, in one batch
            bev = torch.cat([b for b, _ in self._frames])  # (T, S, d_enc)
            n = len(bev)
            vis = self.proj(self.qformer(bev, q_ids.expand(n, -1), q_mask.expand(n, -1)))  # (T, Q, D)
            self._frames = deque(zip(bev.split(1), vis.unbind(0)), maxlen=self.cfg.history)


class Perception(NamedTuple):
    """What the safety heads see in the new frame (bevdriver.safety)."""

    detection: np.ndarray  # (20, 20, 7) float32 grid, occupancy in [0, 1] (labels.py layout)
    p_light: np.ndarray  # (4,) over LIGHT_CLASSES
    p_junction: float  # P(the ego is inside a junction)
    offroad: np.ndarray  # (20, 20) float32 P(the cell is sidewalk or other: not to be driven on)


class StepOutput(NamedTuple):
    waypoints: np.ndarray  # (5, 2) float32, ego frame (x forward, y left), m, 0.5 s apart
    p_done: float  # P(the current instruction is completed)
    p_brake: float | None  # P(brake now); None without the brake flag
    perception: Perception | None = None  # the safety heads' outputs; None without them


def parameter_counts(model: BEVDriver) -> dict[str, int]:
    """Parameters per module (LoRA adapters counted inside ``llm``, also shown alone)."""
    counts = {name: sum(p.numel() for p in mod.parameters())
              for name, mod in (("encoder", model.encoder), ("qformer", model.qformer), ("proj", model.proj),
                                ("llm", model.llm), ("waypoint_head", model.waypoint_head),
                                ("completion_head", model.completion_head), ("brake_head", model.brake_head),
                                ("safety_head", model.safety_head))
              if mod is not None}
    counts["llm_lora"] = sum(p.numel() for n, p in model.llm.named_parameters() if "lora_" in n)
    counts["total"] = sum(p.numel() for p in model.parameters())
    return counts
