"""BEVDriver as a benchmark agent, at the ``sensors`` access level.

Each step: the cameras and LiDAR of the Observation go through the dataset contract's
``live_frame`` (the same JPEG q90 / float16 round trip as the recorded training data) and
``frame_inputs``; the model encodes the new frame, reads the instruction with its history of up to
40 frames and predicts five waypoints (ego frame, 0.5 s apart) and P(instruction done); LMDrive's
two PID controllers (``langauto.control.WaypointController``) turn the waypoints into a control
(a checkpoint trained with the optional brake flag also brakes where P(brake now) > the
controller's ``brake_flag_p``; one with the optional safety heads caps the desired speed by
``bevdriver.safety.speed_limit``: objects in the waypoints' corridor, a red light, waypoints
leading off the road; ``safety=False`` switches that off). ``guard=True`` (not the paper's, off
by default) adds ``bevdriver.guard``: the raw LiDAR points in the waypoints' corridor cap the desired
speed so the car stops short of the first obstacle; ``guard`` may also be a dict of ``GuardConfig``
fields (it is then on). ``pid`` (a dict of ``PIDConfig`` fields) overrides the checkpoint's controller
settings, e.g. ``{"turn_mode": "pursuit"}``. ``done_reset=True`` uses the completion flag as LMDrive
does: where P(instruction done) passes 0.5, the history of frames is dropped (the instruction stays
until the harness changes it). ``lane=true`` (not the paper's, off by default) adds ``bevdriver.lane``:
the committed LiDAR lane head (``lane=DIR``: a folder written by ``bevdriver train-lane``) sees the car's
offset and heading in its lane, and the waypoints are moved sideways back onto it (and, with a
``turn_gain``, their turn tightened in a junction) before anything else reads them; ``lane`` may also
be a dict ``{"path": DIR, ...}`` with the rule's ``LaneConfig`` fields (the gains, the clip).
Nothing else reaches it: no route, no labels, no world state.
"""

from __future__ import annotations

from pathlib import Path

from langauto.agents.base import Agent, Observation, RouteInfo

DEFAULT_CHECKPOINT = Path(__file__).parent / "checkpoints" / "tiny"
DEFAULT_LANE = Path(__file__).parent / "checkpoints" / "lane-tiny"  # the committed lane head (lane=true)


class BEVDriverAgent(Agent):
    name = "bevdriver"
    access = "sensors"
    needs_sensors = True

    def __init__(self, checkpoint: str | None = None, threads: int = 1, blank_instruction: bool = False,
                 safety: bool = True, guard: bool | dict = False, merge_lora: bool = False, done_reset: bool = False,
                 pid: dict | None = None, lane: bool | str | dict = False):
        import torch

        # one thread on purpose: with a second process busy beside it, OpenMP spin-waiting made a
        # ResNet-18 over four cameras 20x slower at 2 threads than at 1 (measured)
        torch.set_num_threads(max(1, int(threads)))
        from bevdriver.checkpoint import load_checkpoint, provenance
        from bevdriver.guard import GuardConfig
        from bevdriver.safety import SafetyConfig
        from langauto.control import PIDConfig, WaypointController

        if pid is not None and not isinstance(pid, dict):
            raise ValueError(f"pid: expected a dict of PIDConfig fields, got {pid!r}")
        PIDConfig.from_dict(pid or {})  # an unknown or bad field fails before the model loads
        folder = Path(checkpoint) if checkpoint else DEFAULT_CHECKPOINT
        self.model, meta = load_checkpoint(folder)
        if not isinstance(merge_lora, bool):
            raise ValueError(f"merge_lora: expected true or false, got {merge_lora!r}")
        if merge_lora:  # the adapters folded into the LLM's weights: a faster step, the same waypoints to rounding
            self.model.merge_lora()
        self.lidar_points = int(meta.get("lidar_points", 4096))
        self.rig = meta.get("rig", "default")  # the sensor rig its data was rendered with: langauto run renders it
        self.provenance = provenance(folder)  # its content hash (and recipe): every result row names it
        # the checkpoint's controller, with any fields the run overrides (e.g. {"turn_mode": "pursuit"})
        self.controller = WaypointController(PIDConfig.from_dict({**meta.get("pid", {}), **(pid or {})}))
        # the safety layer (not the paper's): a checkpoint with the safety heads and their rule, unless switched off
        if not isinstance(safety, bool):
            raise ValueError(f"safety: expected true or false, got {safety!r}")
        # a rule written before the road head existed has no "road" key: its head was never trained, so off
        self.safety = SafetyConfig.from_dict({"road": False, **meta["safety"]}) if (
            safety and "safety" in meta and self.model.safety_head is not None) else None
        self.last_limit: tuple[float, str] | None = None  # (speed cap m/s, why) of the last step, with the layer
        if isinstance(guard, dict):
            self.guard = GuardConfig.from_dict(guard)
        elif isinstance(guard, bool):
            self.guard = GuardConfig() if guard else None
        else:
            raise ValueError(f"guard: expected true, false or a dict of GuardConfig fields, got {guard!r}")
        self.last_guard: tuple[float, float] | None = None  # (speed cap m/s, obstacle arc m) of the last step
        self.lane = _lane_head(lane)  # the LiDAR lane head, or None
        if self.lane is not None:
            from bevdriver.lane import lane_hash

            self.provenance = {**self.provenance, "lane": lane_hash(_lane_folder(lane))}
        self.last_lane = None  # the lane head's LaneEstimate of the last step
        self.blank_instruction = bool(blank_instruction)  # the language ablation: the model reads ""
        if not isinstance(done_reset, bool):
            raise ValueError(f"done_reset: expected true or false, got {done_reset!r}")
        self.done_reset = done_reset
        self.resets = 0  # history drops by the completion flag this route
        self.last_waypoints = None  # (5, 2) ego frame, for whoever draws them
        self.last_model_waypoints = None
        self.last_p_done = 0.0
        self.last_p_brake = None  # P(brake now) when the checkpoint has the brake flag
        self.last_notes: dict[str, float] = {}  # the last step's numbers for the episode log

    def reset(self, info: RouteInfo) -> None:
        self.model.new_episode()
        self.controller.reset()
        self.last_limit = self.last_guard = self.last_lane = None
        self.resets = 0

    def act(self, obs: Observation):
        from bevdriver.data import frame_inputs
        from langauto.dataset import live_frame

        frame = live_frame(obs.cameras, obs.lidar)
        x = frame_inputs(frame, self.lidar_points)
        cams = x["rgb"].permute(0, 2, 3, 1)  # (4, 3, H, W) -> (4, H, W, 3) uint8
        text = "" if self.blank_instruction else obs.instruction
        out = self.model.step(cams, x["lidar"], obs.speed_mps, text)
        self.last_waypoints, self.last_p_done, self.last_p_brake = out.waypoints, out.p_done, out.p_brake
        self.last_model_waypoints = out.waypoints  # the model's own (last_waypoints: after the lane rule, if on)
        if self.done_reset and out.p_done > 0.5:  # the instruction is done: what comes next starts a fresh history
            self.model.forget_frames()
            self.resets += 1
        waypoints = out.waypoints  # (5, 2) ego frame: what the rules and the controller read
        if self.lane is not None:
            from bevdriver.lane import lane_shift

            self.last_lane = self.lane.estimate(frame.lidar)
            waypoints = lane_shift(waypoints, self.last_lane, self.lane.cfg)
            self.last_waypoints = waypoints
        limit = None
        if self.safety is not None:
            from bevdriver.safety import speed_limit

            seen = out.perception
            self.last_limit = speed_limit(seen.detection, seen.p_light, seen.p_junction, waypoints, self.safety,
                                          seen.offroad)
            limit = self.last_limit[0]
        if self.guard is not None:
            from bevdriver.guard import guard_limit

            self.last_guard = guard_limit(frame.lidar, waypoints, self.guard)
            limit = self.last_guard[0] if limit is None else min(limit, self.last_guard[0])
        control = self.controller.step(waypoints, obs.speed_mps, out.p_brake, limit)
        # the episode log's notes: the desired speed the waypoints ask for before any cap, and after them
        wp = out.waypoints
        raw = float(((wp[0] - wp[1]) ** 2).sum() ** 0.5) / self.controller.cfg.waypoint_dt_s
        self.last_notes = {"desired_raw_mps": raw, "desired_mps": self.controller.last.desired_speed_mps,
                           "p_done": out.p_done, **({"p_brake": out.p_brake} if out.p_brake is not None else {})}
        if self.last_lane is not None:
            self.last_notes.update({"lane_offset_m": self.last_lane.offset_m, "lane_heading_rad": self.last_lane.heading_rad,
                                    "lane_p_junction": self.last_lane.p_junction})
        return control


def _lane_folder(lane: bool | str | dict) -> str:
    if isinstance(lane, bool):
        return str(DEFAULT_LANE) if lane else ""
    return lane.get("path", "") if isinstance(lane, dict) else lane


def _lane_head(lane: bool | str | dict):
    """The ``lane`` option: false or "" (off), true (the committed head), a lane folder, or {"path": folder,
    LaneConfig rule fields...}."""
    if not isinstance(lane, (bool, str, dict)):
        raise ValueError(f"lane: expected true, false, a lane folder (bevdriver train-lane's OUT/lane) or a dict "
                         f"with its \"path\", got {lane!r}")
    folder = _lane_folder(lane)
    if not folder:
        if isinstance(lane, dict):
            raise ValueError("lane: the dict needs a \"path\" (the lane folder)")
        return None
    from bevdriver.lane import load_lane

    return load_lane(folder, {k: v for k, v in lane.items() if k != "path"} if isinstance(lane, dict) else None)
