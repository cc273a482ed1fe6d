"""The driving heads on the LLM's hidden state: GRU waypoints, the instruction-completion flag and
(optional, not the paper's) a brake flag.

Waypoints are five ego-frame positions (x forward, y left, metres) 0.5 s apart, predicted
autoregressively as in InterFuser / LMDrive: the GRU's initial state comes from the LLM feature
(and the ego speed, so a frozen encoder need not carry it), each step takes the previous waypoint
as input and outputs the displacement to the next one, starting from the origin. With
``speed_prior`` each displacement is added to driving straight on at the current speed
(``speed * dt_s`` along x): the head starts as the constant-speed extrapolation and learns only
the change (braking, starting, turning) instead of having to find ``x = v t`` itself first. Without
``speed_input`` the head never sees the ego speed (its input is 0, and so is the prior): how fast to
go must come from what the LLM feature shows, not from how fast the car already goes (the inertia
shortcut of behaviour cloning, Codevilla et al. 2019).
"""

from __future__ import annotations

import torch
import torch.nn as nn

SPEED_SCALE_MPS = 10.0  # speeds are divided by this before entering the head


class WaypointGRU(nn.Module):
    def __init__(self, in_dim: int, hidden: int = 64, waypoints: int = 5, speed_prior: bool = False,
                 dt_s: float = 0.5, speed_input: bool = True):
        super().__init__()
        if speed_prior and not speed_input:
            raise ValueError("speed_prior: needs speed_input (the prior is driving on at the current speed)")
        self.waypoints, self.speed_prior, self.dt_s, self.speed_input = waypoints, False, dt_s, speed_input
        self.init = nn.Linear(in_dim + 1, hidden)
        self.gru = nn.GRUCell(2, hidden)
        self.delta = nn.Linear(hidden, 2)
        if speed_prior:
            self.use_speed_prior()

    def use_speed_prior(self) -> None:
        """Switch the speed prior on and zero the displacement layer: an untrained head then
        predicts exactly the constant-speed extrapolation."""
        if not self.speed_input:
            raise ValueError("speed_prior: needs speed_input (the prior is driving on at the current speed)")
        self.speed_prior = True
        nn.init.zeros_(self.delta.weight)
        nn.init.zeros_(self.delta.bias)

    def forward(self, feat: torch.Tensor, speed: torch.Tensor) -> torch.Tensor:
        """feat (N, D), speed (N,) m/s -> waypoints (N, K, 2) ego frame, metres."""
        feat = feat.float()
        if not self.speed_input:
            speed = torch.zeros_like(speed)  # the input stays (the same weights' shape), its value never reaches it
        h = torch.tanh(self.init(torch.cat([feat, speed[:, None].float() / SPEED_SCALE_MPS], dim=-1)))  # (N, H)
        wp = feat.new_zeros(feat.shape[0], 2)  # (N, 2) the ego at t = 0
        prior = torch.zeros_like(wp)  # (N, 2) the step of driving on at the current speed
        if self.speed_prior:
            prior[:, 0] = speed.float() * self.dt_s
        out = []
        for _ in range(self.waypoints):
            h = self.gru(wp, h)  # (N, H)
            wp = wp + prior + self.delta(h)  # (N, 2)
            out.append(wp)
        return torch.stack(out, dim=1)  # (N, K, 2)


class FlagHead(nn.Module):
    """2-layer MLP: logits (no, yes) for a per-frame flag: "the current instruction is completed"
    (the paper's completion head) or "brake now" (the optional brake flag, trained on the expert's
    brake, ``HeadsConfig.brake``)."""

    def __init__(self, in_dim: int, hidden: int = 64):
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(in_dim, hidden), nn.ReLU(), nn.Linear(hidden, 2))

    def forward(self, feat: torch.Tensor) -> torch.Tensor:
        """feat (N, D) -> logits (N, 2)."""
        return self.mlp(feat.float())
