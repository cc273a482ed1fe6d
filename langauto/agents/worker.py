"""The agent's side of the process boundary: ``python -m langauto.agents.worker FD PARENT_PID NAME OPTIONS``.

Builds the agent, says hello (its name and access level), then answers each request: ``reset``
with ``K``, ``act`` with ``C`` + three doubles (read from the agent's answer by
:func:`~langauto.agents.base.control_numbers`; nothing of the answer's own methods runs in the
harness), followed by the agent's ``last_waypoints`` when it has them (a count byte and 2K doubles,
see :func:`~langauto.agents.process.waypoints_of`) and its ``last_notes`` (JSON, see ``notes_of``). An exception in the agent is answered with ``E`` and its traceback's tail.
"""

from __future__ import annotations

import ctypes
import json
import os
import pickle
import signal
import struct
import sys
import traceback
from multiprocessing.connection import Connection

CONTROL = struct.Struct("<3d")


def pack_answer(answer, agent) -> bytes:
    """``C`` + (steer, throttle, brake) [+ K + the (K, 2) waypoints, K = 0 for none] as little-endian
    doubles [+ the step's notes as JSON]."""
    from langauto.agents.base import control_numbers
    from langauto.agents.process import notes_of, waypoints_of

    body = b"C" + CONTROL.pack(*control_numbers(answer))
    wp = waypoints_of(getattr(agent, "last_waypoints", None))
    notes = notes_of(getattr(agent, "last_notes", None))
    if wp is not None or notes:
        body += bytes([0 if wp is None else len(wp)]) + (b"" if wp is None else wp.astype("<f8").tobytes())
    if notes:
        body += json.dumps(notes).encode()
    return body


def _die_with_parent(parent_pid: int) -> None:
    try:
        ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG: go when the route's process goes
    except (OSError, AttributeError):
        pass
    if parent_pid and os.getppid() != parent_pid:  # 0: in a sandbox's PID namespace (bwrap --die-with-parent)
        os._exit(0)


def _error(exc: BaseException) -> bytes:
    """The exception on the first line, the traceback's tail after it."""
    return (f"{type(exc).__name__}: {exc}".splitlines()[0][:300] + "\n" + traceback.format_exc()[-1500:]).encode()


def main(argv: list[str]) -> int:
    fd, parent_pid, name, options = int(argv[0]), int(argv[1]), argv[2], json.loads(argv[3])
    _die_with_parent(parent_pid)
    conn = Connection(fd)
    try:
        from langauto.agents import load_agent

        agent = load_agent(name, options)
        hello = {"name": str(getattr(agent, "name", name)), "access": getattr(agent, "access", "sensors"),
                 "needs_sensors": bool(getattr(agent, "needs_sensors", False)), "rig": getattr(agent, "rig", None),
                 "provenance": getattr(agent, "provenance", None)}
        conn.send_bytes(b"H" + json.dumps(hello).encode())
    except Exception as exc:
        conn.send_bytes(b"E" + _error(exc))
        return 1
    from langauto.agents.base import InvalidControl

    while True:
        try:
            msg = pickle.loads(conn.recv_bytes())
        except EOFError:
            return 0
        if msg[0] == "close":
            return 0
        try:
            if msg[0] == "reset":
                agent.reset(msg[1])
                conn.send_bytes(b"K")
                continue
            answer = agent.act(msg[1])
        except Exception as exc:
            conn.send_bytes(b"E" + _error(exc))
            continue
        try:
            conn.send_bytes(pack_answer(answer, agent))
        except InvalidControl as exc:
            conn.send_bytes(b"I" + str(exc).encode())


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
