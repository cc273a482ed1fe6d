"""LangAuto as a Gymnasium environment: ``import langauto.gym`` registers ``LangAuto-v0`` and its variants.

``reset(seed=...)`` picks one of the benchmark routes and a scenario seed from the env's generator,
starts the World and returns the first observation; ``step((steer, throttle, brake))`` drives one
0.1 s step. It is ``langauto run``'s loop cut at the agent: the same World, route frame, instruction
timeline, observation fields, control check, episode log and metrics: the env holds a
``langauto.rollout.Rollout`` and calls its two halves (``observe``, ``advance``) where ``langauto
run`` calls ``Rollout.run``, so a finished episode's score is what ``langauto rescore`` computes
from its log (tested).

- **Observations** (a ``Dict``) at the access level asked for: ``speed_mps``, ``instruction`` and
  ``notice`` (``Text``, exactly as shown) and, with ``sensors`` (the default), ``cameras``
  (front/left/right/rear (H, W, 3) uint8) and ``lidar`` ((P_max, 4) float32 x, y, z, intensity in the
  ego frame, zero-padded; ``lidar_points`` says how many rows are real). ``labels`` adds the
  detection grid, the birdview, the light state, stop sign, junction flags and the instruction id.
  ``privileged`` is not offered: the World's state is not a space.
- **Reward**: the step's change of the LB-1.0 driving score, as a fraction (the rewards of an episode
  sum to its DS / 100); ``info`` has ``rc``, ``is``, ``ds`` (percent), ``infractions`` (counts so far),
  ``new_infractions`` and ``off_route_pct``, and at the end ``result``, the row ``langauto run``
  writes. The last step's reward uses the row itself, so the sum is the episode's exact DS.
- ``reset``'s ``info``: the route's id, town, weather and scenario seed at the ``labels`` level;
  nothing at ``sensors`` (those name the route in the committed files).
- **Ends**: ``terminated`` for completed, route deviation, agent blocked and an invalid control;
  ``truncated`` for the route's timeout (0.8 s per metre + 5 s).
- ``out_dir``: keep each episode's log in ``OUT/episodes`` and its row in ``OUT/results.jsonl``, so
  ``langauto rescore OUT`` checks it.

libsumo runs one simulation per process: resetting one LangAuto env closes the World of any other in
the same process (that one must be reset again). Run several with ``gymnasium.vector.AsyncVectorEnv``
(one process each).

Ids: ``LangAuto-v0`` (every committed route), ``LangAuto-{tier}-v0``, ``LangAuto-{town}-v0`` and
``LangAuto-{town}-{tier}-v0`` (tiers tiny/short/long, the eight towns).
"""

from __future__ import annotations

import dataclasses
import json
import string
import tempfile
import time
import weakref
from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from langauto.agents.process import AgentFailure
from langauto.episode import EpisodeWriter, compress
from langauto.instructions import PRESETS as INSTRUCTION_PRESETS
from langauto.metrics import RunningScore
from langauto.rollout import Rollout, Tick, start_course
from langauto.routes import DEFAULT_COUNTS, default_route_file, load_routes
from langauto.runner import RunConfig, episode_paths, finish_log, open_sensors, row_meta, scenario_for
from sumo_scenarios.sim import World

CHARSET = string.ascii_letters + string.digits + string.punctuation + " "  # every instruction and notice
MAX_TEXT = 256
LIGHTS = ("none", "red", "yellow", "green", "off")
SPEED_MAX_MPS = 50.0
_ACTIVE: weakref.ref | None = None  # the env holding this process's simulation


class LangAutoEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, tiers=("tiny",), towns=None, access: str = "sensors", sensors: bool = True,
                 rig: str = "default", instructions: str = "langauto", traffic_scale: float = 0.5,
                 pedestrians: int = 40, route_seed: int | None = None, out_dir: str | None = None,
                 render_mode: str | None = None):
        from langauto.routes import benchmark_routes
        from towns import TOWN_NAMES

        if access not in ("sensors", "labels"):
            raise ValueError(f"access {access!r}: expected sensors or labels (privileged needs the World's state, "
                             "which is not a space: use langauto run)")
        if access == "labels" and not sensors:
            raise ValueError("access labels needs sensors=True (the labels come from the sensor frame)")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode {render_mode!r}: expected None or rgb_array")
        tiers = (tiers,) if isinstance(tiers, str) else tuple(tiers)
        if route_seed is not None:
            routes = benchmark_routes(tuple(towns or TOWN_NAMES), {t: DEFAULT_COUNTS[t] for t in tiers}, route_seed)
        else:
            routes = [r for t in tiers for r in load_routes(default_route_file(t))]
            routes = [r for r in routes if not towns or r.town in towns]
        if not routes:
            raise ValueError(f"no routes for tiers {tiers} and towns {towns}")
        self.routes = routes
        self.access, self.sensors, self.render_mode = access, bool(sensors), render_mode
        self.cfg = RunConfig(agent="gym", instructions=INSTRUCTION_PRESETS[instructions], traffic_scale=traffic_scale,
                             pedestrians=pedestrians, rig=rig, route_seed=route_seed)
        self.out_dir = Path(out_dir) if out_dir else None
        self.episodes = 0
        self._world = self._writer = self._tmp = self._ro = None
        self._done = True
        self.action_space = spaces.Box(np.array([-1.0, 0.0, 0.0], np.float32), np.array([1.0, 1.0, 1.0], np.float32),
                                       dtype=np.float32)  # steer (+ right), throttle, brake
        self.observation_space = self._space()

    # ------------------------------------------------------------------ spaces
    def _space(self) -> spaces.Dict:
        from sumo_scenarios.sensors.rig import PRESETS

        text = spaces.Text(MAX_TEXT, min_length=0, charset=CHARSET)
        d = {"speed_mps": spaces.Box(0.0, SPEED_MAX_MPS, (1,), np.float32), "instruction": text, "notice": text}
        rig = PRESETS[self.cfg.rig]
        if self.sensors:
            d["cameras"] = spaces.Dict({c.name: spaces.Box(0, 255, (c.height, c.width, 3), np.uint8)
                                        for c in rig.cameras})
            n, r = rig.lidar.channels * rig.lidar.azimuth_steps, rig.lidar.range_m + 5.0
            d["lidar"] = spaces.Box(-r, r, (n, 4), np.float32)
            d["lidar_points"] = spaces.Box(0, n, (), np.int64)
        if self.access == "labels":
            s = rig.bev_size
            d["detection"] = spaces.Box(-1e3, 1e3, (20, 20, 7), np.float32)
            d["bev"] = spaces.Box(0, 22, (s, s), np.uint8)
            d["light_state"] = spaces.Discrete(len(LIGHTS))
            d["stop_sign"] = spaces.Discrete(2)
            d["junction"] = spaces.Discrete(2)
            d["instruction_id"] = spaces.Discrete(66, start=-1)
        return spaces.Dict(d)

    def _obs(self, step: int) -> dict:
        """The runner's Observation for this step, as the space's plain arrays."""
        o = self._observed
        out = {"speed_mps": np.array([min(max(o.speed_mps, 0.0), SPEED_MAX_MPS)], np.float32),
               "instruction": o.instruction[:MAX_TEXT], "notice": o.notice[:MAX_TEXT]}
        if self.sensors:
            out["cameras"] = {k: np.array(v) for k, v in o.cameras.items()}
            space = self.observation_space["lidar"]
            lidar = np.zeros(space.shape, np.float32)
            k = min(len(o.lidar), len(lidar))
            lidar[:k] = np.clip(o.lidar[:k], space.low[0], space.high[0])
            out["lidar"], out["lidar_points"] = lidar, np.array(k, np.int64)
        if self.access == "labels":
            lb = o.labels
            out.update(detection=np.array(lb.detection, np.float32), bev=np.array(lb.bev, np.uint8),
                       light_state=LIGHTS.index(lb.light_state) if lb.light_state in LIGHTS else 0,
                       stop_sign=int(lb.stop_sign), junction=int(lb.junction),
                       instruction_id=int(np.clip(o.instruction_id, -1, 64)))
        return out

    # ------------------------------------------------------------------ the API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        global _ACTIVE
        super().reset(seed=seed)
        self._close_world()
        other = _ACTIVE() if _ACTIVE is not None else None
        if other is not None and other is not self:
            other._close_world()  # libsumo: one simulation per process
        _ACTIVE = weakref.ref(self)
        route = self.routes[int(self.np_random.integers(len(self.routes)))]
        rep, self.episodes = self.episodes, self.episodes + 1
        sc = dataclasses.replace(scenario_for(route, rep, self.cfg), seed=int(self.np_random.integers(2**31)))
        self._t0 = time.perf_counter()
        if self.out_dir is not None:
            log_path = episode_paths(self.out_dir, route.id, rep)[0]
        else:
            self._tmp = tempfile.TemporaryDirectory(prefix="langauto-gym-")
            log_path = Path(self._tmp.name) / "episode.jsonl"
        self._world = World(sc, route=route.edges, start_s_m=route.start_s_m)
        st = self._world.start()
        course = start_course(self._world, route, rep, sc.seed, self.cfg.instructions)
        self._meta = {**row_meta(route, rep, self.cfg, self.access, "in-process"), "seed": sc.seed}
        self._writer = EpisodeWriter(log_path, course.log, self._meta)
        self._log_path, self._route, self._rep = log_path, route, rep
        self._score, self._new = RunningScore(course.log, course.framed.waypoints), []
        sensors = open_sensors(self._world, sc, self.cfg.rig) if self.sensors or self.render_mode else None
        self._ro = Rollout(self._world, st, course, sensors=sensors, hooks=[self._log_step],
                           labels=self.access == "labels" or self.render_mode is not None)
        self._prev = 0.0
        self._done = False
        self._observed = self._ro.observe(self.access)
        names = {"route_id": route.id, "town": route.town, "weather": route.weather, "seed": sc.seed}
        return self._obs(0), (names if self.access != "sensors" else {})  # sensors: nothing that names the route

    def _log_step(self, t: Tick) -> None:
        """The rollout's hook: the episode log's line written, the running score updated."""
        self._writer.step(t.record)
        self._new = self._score.update(t.passed, t.end == "completed")

    def step(self, action):
        if self._done:
            raise RuntimeError("LangAutoEnv.step: the episode is over (or another env took the simulator): reset()")
        log = self._ro.log
        sent = tuple(float(v) for v in np.asarray(action, dtype=np.float64).reshape(-1)[:3])
        self._new = []
        try:
            end = self._ro.advance(sent).end
        except AgentFailure as exc:
            log.termination, log.crash = exc.kind, exc.detail[:300]
            end = exc.kind
            self._ro.step_index += 1
        score = self._score
        info = {"rc": score.rc, "is": score.is_, "ds": score.ds, "off_route_pct": score.off_pct,
                "infractions": _counts(score.found), "new_infractions": [i.kind for i in self._new]}
        ds = score.ds / 100.0
        if end:
            row, _log = finish_log(self._writer, log, self._log_path, time.perf_counter() - self._t0)
            self._keep(row)
            info.update(result=row, rc=row["rc"], ds=row["ds"], **{"is": row["is"]})
            ds = row["ds"] / 100.0
        self._observed = self._ro.observe(self.access)
        obs = self._obs(self._ro.step_index)
        reward, self._prev = float(ds - self._prev), ds
        if end:
            self._done = True
            self._close_world()
        return obs, reward, bool(end and end != "timeout"), end == "timeout", info

    def render(self):
        if self.render_mode != "rgb_array" or self._ro is None:
            return None
        from langauto.video import Hud, RouteVideo
        from sumo_scenarios.sensors.rig import PRESETS

        if self._ro.frame is None:
            return None
        log, st, shown = self._ro.log, self._ro.state, self._ro.shown
        rec = log.steps[-1] if log.steps else None
        hud = Hud(st.time_s, st.ego.speed_mps, *(rec.applied if rec else (0.0, 0.0, 0.0)),
                  shown.text, shown.notice, shown.misleading, self._score.rc, self._score.is_,
                  self._score.ds, (), f"{self._route.id}")
        return RouteVideo(Path("unused.mp4")).compose_sensors(self._ro.frame, hud, None, PRESETS[self.cfg.rig])

    def close(self):
        self._close_world()
        super().close()

    # ------------------------------------------------------------------ housekeeping
    def _keep(self, row: dict) -> None:
        if self.out_dir is None:
            return
        partial, kept = episode_paths(self.out_dir, self._route.id, self._rep)
        compress(partial, kept)
        partial.unlink(missing_ok=True)
        with (self.out_dir / "results.jsonl").open("a") as f:
            f.write(json.dumps(row, sort_keys=True) + "\n")

    def _close_world(self) -> None:
        if self._writer is not None:
            self._writer.close()  # an episode cut short keeps its log as not finished (OUT/episodes/.*.partial)
        if self._world is not None:
            self._world.close()
            self._world = None
        self._done = True
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None


def _counts(found) -> dict:
    out: dict = {}
    for inf in found:
        out[inf.kind] = out.get(inf.kind, 0) + 1
    return out


def _register() -> None:
    from towns import TOWN_NAMES

    entry = "langauto.gym:LangAutoEnv"
    variants = {"LangAuto-v0": {"tiers": tuple(DEFAULT_COUNTS)}}
    for tier in DEFAULT_COUNTS:
        variants[f"LangAuto-{tier}-v0"] = {"tiers": (tier,)}
    for town in TOWN_NAMES:
        variants[f"LangAuto-{town}-v0"] = {"tiers": tuple(DEFAULT_COUNTS), "towns": (town,)}
        for tier in DEFAULT_COUNTS:
            variants[f"LangAuto-{town}-{tier}-v0"] = {"tiers": (tier,), "towns": (town,)}
    for env_id, kwargs in variants.items():
        if env_id not in gym.registry:
            gym.register(env_id, entry_point=entry, kwargs=kwargs)


_register()
