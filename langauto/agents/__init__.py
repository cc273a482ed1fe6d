"""Agents: the interface (``base``), the registry, and the process boundary (``process``, ``worker``).

``--agent`` takes ``expert``, ``baseline``, ``bevdriver`` or any ``package.module:Class``. The
project's own expert and baseline run in the route's process; every other agent runs in a process
of its own (:class:`langauto.agents.process.AgentProcess`), where it sees only plain data.
"""

from __future__ import annotations

from importlib import import_module

from langauto.agents.base import (ACCESS_LEVELS, Agent, GroundTruth, InvalidControl, Observation, RouteInfo,
                                  RoutePlan, check_control, control_numbers)

BUILTIN = {"expert": "langauto.agents.expert:ExpertAgent", "baseline": "langauto.agents.baseline:BaselineAgent",
           "bevdriver": "bevdriver.agent:BEVDriverAgent"}  # bevdriver is imported only when asked for
IN_PROCESS = ("expert", "baseline")  # ours, read and trusted: no process boundary needed

__all__ = ["ACCESS_LEVELS", "Agent", "GroundTruth", "InvalidControl", "Observation", "RouteInfo", "RoutePlan",
           "check_control", "control_numbers", "agent_spec", "load_agent", "make_agent", "BUILTIN", "IN_PROCESS"]


def agent_spec(name: str) -> str:
    """``module:Class`` for an agent name; raises ValueError for a name that is neither."""
    if name in BUILTIN:
        return BUILTIN[name]
    module, sep, cls = name.partition(":")
    if sep and module and cls and all(p.isidentifier() for p in (*module.split("."), cls)):
        return name
    raise ValueError(f"unknown agent {name!r}: expected one of {', '.join(BUILTIN)} or package.module:Class")


def load_agent(name: str, options: dict | None = None) -> Agent:
    """Import and build the agent (in the calling process) with ``options`` as keyword arguments,
    checking its declared access level."""
    module, _, cls = agent_spec(name).partition(":")
    agent = getattr(import_module(module), cls)(**(options or {}))
    access = getattr(agent, "access", "sensors")
    if access not in ACCESS_LEVELS:
        raise ValueError(f"agent {name!r} declares access {access!r}: expected one of {', '.join(ACCESS_LEVELS)}")
    return agent


def make_agent(name: str, options: dict | None = None) -> Agent:
    """An agent by name, built in this process (the runner puts all but expert/baseline behind a process)."""
    return load_agent(name, options)
