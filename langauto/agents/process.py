"""The process boundary: an agent in a process of its own, spoken to with plain data.

The route's process starts the agent's (a fresh ``python -m langauto.agents.worker``: nothing of the
World, the runner or the route exists there) and talks to it over a socket pair. Observations go
out pickled (numpy arrays, strings, floats); answers come back as tagged bytes that the harness
parses itself, never unpickles: ``C`` + three little-endian doubles, optionally followed by the
agent's predicted waypoints (one count byte K in 1..10, then 2K little-endian doubles: (K, 2) ego
frame, x forward, y left, metres; drawn in videos, never scored), ``K`` (reset done), ``H`` + JSON
(hello: name and access level), ``I`` + text (an answer that is not a control), ``E`` + text (the
agent raised). Every answer has a deadline: a hung or dead agent fails its route in seconds.
"""

from __future__ import annotations

import json
import math
import os
import pickle
import re
import socket
import struct
import subprocess
import sys
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np

from langauto.agents import ACCESS_LEVELS, IN_PROCESS, Agent, InvalidControl, Observation, RouteInfo
from langauto.agents import control_numbers, load_agent

MAX_ANSWER_BYTES = 1 << 16
CONTROL = struct.Struct("<3d")
MAX_WAYPOINTS = 10  # an agent's predicted waypoints: at most this many rows
WAYPOINT_BOUND_M = 500.0  # and every coordinate within this of the ego


def waypoints_of(value) -> np.ndarray | None:
    """An agent's ``last_waypoints`` as a (K, 2) float64 array (ego frame, x forward, y left, metres) if it
    is one (1 <= K <= MAX_WAYPOINTS, finite, within WAYPOINT_BOUND_M), else None (nothing to draw)."""
    if value is None:
        return None
    try:
        wp = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    if wp.ndim != 2 or wp.shape[1] != 2 or not 1 <= len(wp) <= MAX_WAYPOINTS:
        return None
    if not np.all(np.isfinite(wp)) or np.abs(wp).max() > WAYPOINT_BOUND_M:
        return None
    return wp


MAX_NOTES = 16  # an agent's notes of a step (``last_notes``): at most this many numbers
NOTE_KEY = re.compile(r"[a-z][a-z0-9_]{0,23}")


def notes_of(value) -> dict[str, float]:
    """An agent's ``last_notes`` (what it wants in the episode log beside each step: e.g. the desired speed
    before its caps) if they are a dict of at most MAX_NOTES finite numbers under short snake_case names,
    else {} (nothing to log). Numbers are rounded to 4 decimals."""
    if not isinstance(value, dict) or len(value) > MAX_NOTES:
        return {}
    out = {}
    for k, v in value.items():
        if not isinstance(k, str) or not NOTE_KEY.fullmatch(k) or isinstance(v, bool):
            return {}
        try:
            x = float(v)
        except (TypeError, ValueError):
            return {}
        if not math.isfinite(x):
            return {}
        out[k] = round(x, 4)
    return out


def parse_control(body: bytes) -> tuple[tuple[float, float, float], np.ndarray | None, dict[str, float]]:
    """The body of a ``C`` answer: (steer, throttle, brake), the waypoints sent after them (a count byte,
    0 for none, and 2K doubles) and the step's notes after those (JSON), if any.

    Raises ValueError for anything else: a wrong length, a count above MAX_WAYPOINTS, a count that does
    not match the bytes, non-finite or out-of-bound waypoints, notes that ``notes_of`` would not keep.
    """
    if len(body) == CONTROL.size:
        return CONTROL.unpack(body), None, {}
    if len(body) < CONTROL.size + 1:
        raise ValueError(f"a control of {len(body)} bytes")
    k = body[CONTROL.size]
    end = CONTROL.size + 1 + 16 * k
    if k > MAX_WAYPOINTS or len(body) < end or (k == 0 and len(body) == end):
        raise ValueError(f"a waypoint count of {k} with {len(body) - CONTROL.size - 1} bytes")
    wp = None
    if k:
        wp = np.frombuffer(body, dtype="<f8", count=2 * k, offset=CONTROL.size + 1).reshape(k, 2).astype(np.float64)
        if not np.all(np.isfinite(wp)) or np.abs(wp).max() > WAYPOINT_BOUND_M:
            raise ValueError("waypoints not finite or beyond the bound")
    notes = {}
    if len(body) > end:
        try:
            raw = json.loads(body[end:].decode())
        except (UnicodeDecodeError, json.JSONDecodeError):
            raise ValueError(f"{len(body) - end} bytes after the waypoints that are not notes") from None
        notes = notes_of(raw)
        if notes != raw or not notes:
            raise ValueError("notes that are not a dict of finite numbers under short names")
    return CONTROL.unpack(body[:CONTROL.size]), wp, notes


def checked_rig(rig) -> str | None:
    """An agent's declared rig: None or a rig preset's name (ValueError otherwise)."""
    from sumo_scenarios.sensors.rig import PRESETS

    if rig is not None and rig not in PRESETS:
        raise ValueError(f"the agent declares rig {rig!r}: expected one of {', '.join(PRESETS)} or none")
    return rig


MAX_PROVENANCE = 8  # an agent's provenance: at most this many entries


def checked_provenance(value) -> dict[str, str]:
    """An agent's declared ``provenance`` (what made it: a checkpoint's content hash, its recipe, the
    commit it was trained at), copied into every result row: {} for none, else a dict of at most
    MAX_PROVENANCE short strings (ValueError otherwise)."""
    if value is None:
        return {}
    if not isinstance(value, dict) or len(value) > MAX_PROVENANCE or not all(
            isinstance(k, str) and isinstance(v, str) and 0 < len(k) <= 40 and len(v) <= 100 for k, v in value.items()):
        raise ValueError(f"the agent declares provenance {str(value)[:80]!r}: expected a dict of at most "
                         f"{MAX_PROVENANCE} short strings")
    return dict(value)


class AgentFailure(RuntimeError):
    """The agent failed its route: ``kind`` is agent_error | agent_timeout | agent_died | invalid_control."""

    def __init__(self, kind: str, detail: str):
        super().__init__(f"{kind}: {detail}")
        self.kind, self.detail = kind, detail


class InProcessAgent:
    """One of our own agents (expert, baseline), called directly; the same answers as through a process."""

    isolation = "in-process"

    def __init__(self, name: str, options: dict | None = None):
        self.agent: Agent = load_agent(name, options)
        self.name = getattr(self.agent, "name", name)
        self.access: str = getattr(self.agent, "access", "sensors")
        self.needs_sensors = bool(getattr(self.agent, "needs_sensors", False))
        self.rig = checked_rig(getattr(self.agent, "rig", None))
        self.provenance = checked_provenance(getattr(self.agent, "provenance", None))
        self.last_waypoints: np.ndarray | None = None  # (K, 2) ego frame, from the last act (videos only)
        self.last_notes: dict[str, float] = {}  # the agent's notes of the last act (the episode log's)
        self.sandbox = "none"  # ours, in the route's process

    def reset(self, info: RouteInfo) -> None:
        try:
            self.agent.reset(info)
        except Exception as exc:
            raise AgentFailure("agent_error", f"reset: {type(exc).__name__}: {exc}") from exc

    def act(self, obs: Observation) -> tuple[float, float, float]:
        try:
            answer = self.agent.act(obs)
        except Exception as exc:
            raise AgentFailure("agent_error", f"{type(exc).__name__}: {exc}") from exc
        try:
            numbers = control_numbers(answer)
        except InvalidControl as exc:
            raise AgentFailure("invalid_control", str(exc)) from None
        self.last_waypoints = waypoints_of(getattr(self.agent, "last_waypoints", None))
        self.last_notes = notes_of(getattr(self.agent, "last_notes", None))
        return numbers

    def close(self) -> None:
        pass


class AgentProcess:
    """An agent given by name or ``module:Class``, running in its own process."""

    isolation = "process"

    def __init__(self, name: str, options: dict | None = None, step_timeout_s: float = 5.0,
                 first_step_timeout_s: float = 120.0, sandbox: str = "none", hidden: tuple = ()):
        """``sandbox``: ``bwrap`` starts the worker inside bubblewrap (``langauto.agents.sandbox``; ``hidden``:
        more paths it must not see), ``none`` as a plain child process."""
        from langauto.agents.sandbox import bwrap_argv, resolve

        self.step_timeout_s, self.first_step_timeout_s = step_timeout_s, first_step_timeout_s
        self.sandbox = resolve(sandbox)
        ours, theirs = socket.socketpair()
        env = dict(os.environ)
        # the same imports as here (tests, the user's working folder), nothing else of this process
        paths = [os.getcwd(), *(p for p in sys.path if p and os.path.isdir(p))]
        env["PYTHONPATH"] = os.pathsep.join(dict.fromkeys(paths))
        parent = "0" if self.sandbox == "bwrap" else str(os.getpid())  # another PID namespace: bwrap watches
        argv = [sys.executable, "-m", "langauto.agents.worker", str(theirs.fileno()), parent, name,
                json.dumps(options or {})]
        if self.sandbox == "bwrap":
            from langauto.agents import agent_spec

            argv = bwrap_argv(argv, agent_spec(name).partition(":")[0], options or {}, tuple(map(Path, hidden)))
        self.proc = subprocess.Popen(argv, pass_fds=(theirs.fileno(),), env=env, stdin=subprocess.DEVNULL,
                                     close_fds=True)
        theirs.close()
        self.conn = Connection(ours.detach())
        self._first = True
        self.last_waypoints: np.ndarray | None = None  # (K, 2) ego frame, from the last act (videos only)
        self.last_notes: dict[str, float] = {}  # the agent's notes of the last act (the episode log's)
        tag, body = self._answer(first_step_timeout_s, "starting")
        if tag != b"H":
            self.close()
            raise AgentFailure("agent_error", f"starting: {self._text(tag, body)}")
        try:
            hello = json.loads(body.decode())
            access, agent_name, needs = hello["access"], hello["name"], hello["needs_sensors"]
            if access not in ACCESS_LEVELS or not isinstance(agent_name, str) or not isinstance(needs, bool):
                raise ValueError(access)
            self.rig = checked_rig(hello.get("rig"))
            self.provenance = checked_provenance(hello.get("provenance"))
        except (ValueError, KeyError, TypeError, UnicodeDecodeError) as exc:
            self.close()
            why = f" ({exc})" if type(exc) is ValueError and str(exc).startswith("the agent declares") else ""
            raise AgentFailure("agent_error", f"starting: a malformed hello{why}") from None
        self.access, self.name, self.needs_sensors = access, agent_name[:100], needs

    def reset(self, info: RouteInfo) -> None:
        self._send(("reset", info))
        tag, body = self._answer(self.first_step_timeout_s, "reset")
        if tag != b"K":
            raise AgentFailure("agent_error", f"reset: {self._text(tag, body)}")

    def act(self, obs: Observation) -> tuple[float, float, float]:
        self._send(("act", obs))
        timeout = self.first_step_timeout_s if self._first else self.step_timeout_s
        tag, body = self._answer(timeout, f"step {obs.step}")
        self._first = False
        if tag == b"C":
            try:
                control, self.last_waypoints, self.last_notes = parse_control(body)
            except ValueError as exc:
                raise AgentFailure("agent_error", f"a malformed answer: {exc}") from None
            return control
        if tag == b"I":
            raise AgentFailure("invalid_control", body.decode("utf-8", "replace")[:300])
        raise AgentFailure("agent_error", self._text(tag, body))

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.conn.send_bytes(pickle.dumps(("close",)))
                self.proc.wait(timeout=2.0)
            except (OSError, subprocess.TimeoutExpired):
                pass
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self.conn.close()

    # ------------------------------------------------------------------ wire
    def _send(self, msg) -> None:
        try:
            self.conn.send_bytes(pickle.dumps(msg, protocol=5))
        except OSError:
            raise AgentFailure("agent_died", f"the agent's process is gone (exit code {self._exit_code()})") from None

    def _answer(self, timeout_s: float, what: str) -> tuple[bytes, bytes]:
        try:
            ready = self.conn.poll(timeout_s)
        except OSError:
            ready = True  # a closed socket: recv tells
        if not ready:
            self.proc.kill()
            raise AgentFailure("agent_timeout", f"no answer within {timeout_s:g} s ({what})")
        try:
            data = self.conn.recv_bytes(MAX_ANSWER_BYTES)
        except (EOFError, OSError):
            raise AgentFailure("agent_died", f"the agent's process ended ({what}, exit code {self._exit_code()})") from None
        return data[:1], data[1:]

    def _exit_code(self):
        try:
            return self.proc.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            return None

    @staticmethod
    def _text(tag: bytes, body: bytes) -> str:
        if tag == b"E":
            return body.decode("utf-8", "replace")[:2000]
        return f"an unexpected answer (tag {tag!r})"


def start_agent(name: str, options: dict | None = None, step_timeout_s: float = 5.0,
                first_step_timeout_s: float = 120.0, sandbox: str = "none", hidden: tuple = ()):
    """Our own agents in-process, every other one behind the process boundary (in ``sandbox``)."""
    if name in IN_PROCESS:
        return InProcessAgent(name, options)
    return AgentProcess(name, options, step_timeout_s, first_step_timeout_s, sandbox, hidden)
