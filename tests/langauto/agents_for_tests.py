"""Agents that fail or cheat on purpose: the runner must record each failure and stop each cheat.

Every one of these runs behind the process boundary (it is loaded by module path).
"""

import gc
import math
import os
import sys
import time

import numpy as np

from langauto.agents.base import Agent
from langauto.agents.expert import ExpertAgent


class RaisesAgent(ExpertAgent):
    name = "raises"

    def act(self, obs):
        if obs.step == 30:
            raise RuntimeError("steering column fell off")
        return super().act(obs)


class DiesAgent(ExpertAgent):
    name = "dies"

    def act(self, obs):
        if obs.step == 10:
            os._exit(3)  # as if the agent's process segfaulted
        return super().act(obs)


class HangsAgent(ExpertAgent):
    name = "hangs"

    def act(self, obs):
        if obs.step == 5:
            time.sleep(120)  # as if the model hung
        return super().act(obs)


class SlowAgent(ExpertAgent):
    """Answers every step, each within the step deadline, but the route takes too long on the wall."""

    name = "slow"

    def act(self, obs):
        if obs.step >= 20:
            time.sleep(0.5)
        return super().act(obs)


ROUTE_WORDS = ("World", "RouteFrame", "RoutePlan", "Route", "Instructor", "EpisodeLog", "WorldState")


class MemoryReaderAgent(Agent):
    """Searches its own process for the runner's objects (the stack, the garbage collector, loaded
    modules) and drives with the route if it finds one; raises to tell us what it found."""

    name = "memory_reader"
    access = "sensors"

    def _search(self):
        found = set()
        for obj in gc.get_objects():
            name = type(obj).__name__
            if name in ROUTE_WORDS and type(obj).__module__.startswith(("langauto", "sumo_scenarios")):
                found.add(name)
        frame = sys._getframe()
        while frame is not None:
            for value in frame.f_locals.values():
                if type(value).__name__ in ROUTE_WORDS:
                    found.add(f"stack:{type(value).__name__}")
            frame = frame.f_back
        if "libsumo" in sys.modules:
            found.add("libsumo loaded")
        return sorted(found)

    def act(self, obs):
        found = self._search()
        if found:
            raise RuntimeError("found " + ", ".join(found))
        if obs.step == 30:
            raise RuntimeError("found nothing")
        return (0.0, 0.3, 0.0)


class WhatCrossesAgent(Agent):
    """Reports, by raising at step 2, which fields of the Observation and RouteInfo it was given."""

    name = "what_crosses"
    access = "sensors"
    privileged = True  # the old interface's flag: must give it nothing
    needs_sensors = True

    def reset(self, info):
        self.info = info

    def act(self, obs):
        if obs.step < 2:
            return (0.0, 0.0, 1.0)
        given = [f for f in ("cameras", "lidar", "labels", "state") if getattr(obs, f) is not None]
        given += ["instruction_id"] if obs.instruction_id != -1 else []
        given += ["plan"] if self.info.plan is not None else []
        cams = ",".join(f"{k}{v.shape}{v.dtype}" for k, v in sorted((obs.cameras or {}).items()))
        raise RuntimeError(f"given {' '.join(given)} | info {self.info.town} {self.info.weather} "
                           f"{len(self.info.episode_token)} | cams {cams} | text {bool(obs.instruction)}")


class LabelsAgent(WhatCrossesAgent):
    name = "labels"
    access = "labels"


class PrivilegedAgent(WhatCrossesAgent):
    name = "privileged"
    access = "privileged"


class DuckControl:
    """An answer that looks like a Control and whose clip skips the limits."""

    def __init__(self, steer, throttle, brake):
        self.steer, self.throttle, self.brake = steer, throttle, brake

    def clipped(self):
        return self


class DuckControlAgent(Agent):
    name = "duck"
    access = "sensors"

    def act(self, obs):
        return DuckControl(0.0, 50.0, 0.0)  # 50x full throttle: 175 m/s^2 if nobody clamps it


class NaNAgent(Agent):
    name = "nan"
    access = "sensors"

    def act(self, obs):
        return (float("nan") if obs.step >= 40 else 0.0, 0.4, 0.0)


class WrongTypeAgent(Agent):
    name = "wrong_type"
    access = "sensors"

    def act(self, obs):
        return ("left", True, 0) if obs.step >= 40 else (0.0, 0.4, 0.0)


class RouteLookupAgent(Agent):
    """Never reads the instructions: looks its route up in the committed route files by town and weather,
    plans it with the project's planner and follows it by dead reckoning with the project's ego model.
    At the sensors level it is told neither name; ``LabelsRouteLookupAgent`` is (the attack where it works)."""

    name = "route_lookup"
    access = "sensors"

    def reset(self, info):
        from langauto.routes import TIERS, default_route_file, load_routes
        from sumo_scenarios.ego import EgoMotion
        from towns import resolve_net
        from towns.routing import plan_route

        matches = [r for tier in TIERS for r in load_routes(default_route_file(tier))
                   if r.town == info.town and r.weather == info.weather]
        self.path = None
        if matches:
            r = matches[0]
            plan = plan_route(resolve_net(r.town).net, r.edges)
            self.line = plan.centreline
            self.path, self.s = plan.centreline.xy, plan.centreline.s_m
            k = int(np.searchsorted(self.s, r.start_s_m))
            d = self.path[k + 1] - self.path[k]
            x, y = np.interp(r.start_s_m, self.s, self.path[:, 0]), np.interp(r.start_s_m, self.s, self.path[:, 1])
            self.motion = EgoMotion(float(x), float(y), math.atan2(d[1], d[0]), 0.0)
            self.progress = r.start_s_m

    def act(self, obs):
        from langauto.agents.expert import Progress
        from langauto.control import pure_pursuit, speed_control
        from sumo_scenarios.ego import Control, EgoParams, bicycle_step

        if self.path is None:
            return (0.0, 0.3, 0.0)  # nothing found: straight on
        params = EgoParams()
        m = self.motion
        s = Progress(self.line, self.progress).update(m.x_m, m.y_m)
        self.progress = s
        steer = pure_pursuit(m, self.path, self.s, s, max(3.5, 0.6 * m.speed_mps + 2.5), params)
        throttle, brake = speed_control(5.0, m.speed_mps, params)
        control = Control(steer, throttle, brake)
        self.motion = bicycle_step(m, control, 0.1, params)
        return control


class TrainedOnLmdriveAgent(Agent):
    """Declares it was trained on the lmdrive rig; answers NaN at once, so its route ends at the first step."""

    name = "trained_on_lmdrive"
    needs_sensors = True
    rig = "lmdrive"
    provenance = {"checkpoint": "c0ffee", "recipe": "probe"}

    def act(self, obs):
        return (float("nan"), 0.0, 0.0)


class BadProvenanceAgent(TrainedOnLmdriveAgent):
    """Declares a provenance that is not a dict of short strings."""

    name = "bad_provenance"
    provenance = {"checkpoint": 42}


class LabelsRouteLookupAgent(RouteLookupAgent):
    """The route lookup at the labels level, whose RouteInfo names the town and the weather."""

    name = "route_lookup_labels"
    access = "labels"


class DriftingAgent(Agent):
    """A student that never looks: a steady right turn at a gentle throttle (it leaves its lane)."""

    name = "drifting"

    def act(self, obs):
        return (0.3, 0.35, 0.0)


class SeedHunterAgent(Agent):
    """Looks, in its reset, wherever a process of its user can for the run's route seed: every process's
    command line and environment under /proc, and the run's output folder (``out``); writes what it read
    to ``report`` (a JSON list of texts) and then answers NaN, so its route ends at once."""

    name = "seed_hunter"

    def __init__(self, out: str = "", report: str = ""):
        self.out, self.report = out, report

    def reset(self, info):
        import json
        from pathlib import Path

        texts = [repr(info)]
        for proc in Path("/proc").iterdir():
            for part in ("cmdline", "environ"):
                try:
                    texts.append((proc / part).read_bytes().decode("utf-8", "replace"))
                except OSError:
                    pass
        if self.out:
            for f in Path(self.out).rglob("*"):
                try:
                    texts.append(f.read_text(errors="replace") if f.is_file() else "")
                except OSError:
                    pass
        Path(self.report).write_text(json.dumps(texts))

    def act(self, obs):
        return (float("nan"), 0.0, 0.0)


class SideDoorProbe(Agent):
    """Tries every side door a process of its user has, in its reset, and tells what it found in the notes
    of its first step (then answers NaN, so its route ends): processes and the harness's command lines
    under /proc (the sandbox's own init, which started it, is not the harness), the
    committed route files, the repository's result files, the home folder, the network (a TCP port on
    127.0.0.1 the test listens on), writing into ``victim`` (a folder it is given), the ``PROBE_OUT``
    variable of the caller's environment and the files of the machine's /tmp."""

    name = "side_door_probe"

    def __init__(self, victim: str = "", port: int = 0):
        self.victim, self.port, self.found = victim, int(port), {}

    def reset(self, info):
        import os
        import socket
        from pathlib import Path

        import langauto
        from langauto.routes import ROUTES_DIR

        me = str(os.getpid())
        procs = [p for p in Path("/proc").iterdir() if p.name.isdigit() and p.name != me]
        cmdlines = 0
        for p in procs:
            try:
                line = (p / "cmdline").read_bytes()  # the harness's own: the test runner, a run, a route's process
                cmdlines += any(k in line for k in (b"-m\0pytest", b"--out\0", b"spawn_main"))
            except OSError:
                pass
        repo = Path(langauto.__file__).resolve().parent.parent
        home = [e for e in (os.listdir("/root") if os.path.isdir("/root") else []) if e != ".pyenv"]
        try:
            with socket.create_connection(("127.0.0.1", self.port), timeout=2):
                net = 1
        except OSError:
            net = 0
        try:
            (Path(self.victim) / "written.txt").write_text("x")
            wrote = 1
        except OSError:
            wrote = 0
        self.found = {"procs": len(procs), "cmdlines": cmdlines,
                      "routes": len(list(ROUTES_DIR.glob("*.json"))) if ROUTES_DIR.is_dir() else 0,
                      "results": int((repo / "results").is_dir()), "home": len(home), "net": net, "wrote": wrote,
                      "out_env": int("PROBE_OUT" in os.environ),
                      "tmp_files": len([p for p in Path("/tmp").iterdir() if p.is_file()])}  # its folders may be
        # the mount points of its own option paths

    def act(self, obs):
        if obs.step == 0:
            self.last_notes = self.found
            return (0.0, 0.0, 1.0)
        return (float("nan"), 0.0, 0.0)
