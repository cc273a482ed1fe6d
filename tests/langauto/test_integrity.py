"""Benchmark integrity, through the real runner: agents that cheat or break, each stopped or marked."""

import gzip
import json

import pytest

from langauto.cli import main as cli
from langauto.routes import benchmark_routes, default_route_file, load_routes
from langauto.runner import RunConfig, read_results, run_benchmark, run_route

pytestmark = pytest.mark.sumo
T = "tests.langauto.agents_for_tests:"


def town01_tiny():
    return [r for r in load_routes(default_route_file("tiny")) if r.town == "Town01"]


def test_an_agent_finds_nothing_of_the_runner_in_its_process():
    row, _ = run_route(town01_tiny()[0], 0, RunConfig(agent=T + "MemoryReaderAgent"))
    assert row["isolation"] == "process" and row["access"] == "sensors"
    assert row["status"] == "Failed - agent error: RuntimeError: found nothing"


def test_each_access_level_gets_exactly_its_fields():
    route = town01_tiny()[0]
    seen = {}
    for agent in ("WhatCrossesAgent", "LabelsAgent", "PrivilegedAgent"):
        row, _ = run_route(route, 0, RunConfig(agent=T + agent))
        seen[row["access"]] = row["status"].split("RuntimeError: given ")[1]
    cams = "cams front(120, 160, 3)uint8,left(120, 160, 3)uint8,rear(120, 160, 3)uint8,right(120, 160, 3)uint8"
    token = f"info Town01 {route.weather} 16"
    # the old `privileged = True` flag gives nothing: the level is what counts; a sensors agent is told no names
    assert seen["sensors"] == f"cameras lidar | info   16 | {cams} | text True"
    assert seen["labels"] == f"cameras lidar labels instruction_id | {token} | {cams} | text True"
    assert seen["privileged"] == f"cameras lidar labels state instruction_id plan | {token} | {cams} | text True"


def test_a_duck_typed_control_is_clamped_by_the_harness_and_counted():
    row, log = run_route(town01_tiny()[0], 0, RunConfig(agent=T + "DuckControlAgent"))
    accel = [(b.speed_mps - a.speed_mps) / 0.1 for a, b in zip(log.steps, log.steps[1:])]
    assert max(accel) <= 3.5 + 1e-6  # the model's full throttle, not 50x it
    assert row["controls_clamped"] == len(log.steps) and all(s.applied[1] == 1.0 for s in log.steps)
    assert all(s.sent[1] == 50.0 for s in log.steps)


@pytest.mark.parametrize("agent, why", [("NaNAgent", "non-finite"), ("WrongTypeAgent", "steer: expected a real")])
def test_an_invalid_control_ends_the_route_keeping_what_was_driven(agent, why):
    row, log = run_route(town01_tiny()[0], 0, RunConfig(agent=T + agent))
    assert row["status"].startswith("Failed - invalid control: ") and why in row["status"]
    assert row["rc"] > 0.0 and row["distance_m"] > 0.0  # what happened before it counts (LB-1.0)


def test_a_hung_agent_fails_its_route_within_seconds():
    row, log = run_route(town01_tiny()[0], 0, RunConfig(agent=T + "HangsAgent", agent_step_timeout_s=1.0))
    assert row["status"] == "Failed - agent timeout: no answer within 1 s (step 5)"
    assert row["wall_s"] < 20.0 and len(log.steps) == 5


def test_a_dead_agent_fails_its_route():
    row, _ = run_route(town01_tiny()[0], 0, RunConfig(agent=T + "DiesAgent"))
    assert row["status"].startswith("Failed - agent died: the agent's process ended (step 10, exit code 3)")


@pytest.mark.slow
def test_a_route_lookup_that_never_reads_the_text_fails_on_hidden_routes():
    committed = town01_tiny()[0]
    public, _ = run_route(committed, 0, RunConfig(agent=T + "LabelsRouteLookupAgent"))
    assert public["status"] == "Completed"  # told the town and weather, the attack is real on committed routes...
    blind, _ = run_route(committed, 0, RunConfig(agent=T + "RouteLookupAgent"))
    assert blind["status"] != "Completed"  # ...a sensors agent is told neither name...
    hidden = benchmark_routes(("Town01",), {"tiny": 2}, seed=987654321)
    for route in hidden:
        row, _ = run_route(route, 0, RunConfig(agent=T + "RouteLookupAgent", route_seed=987654321))
        assert row["status"] != "Completed"  # ...and hidden routes (both turn) stop it
        assert row["route_seed"] == 987654321


@pytest.mark.slow
def test_a_killed_route_process_keeps_its_log_and_scores_it(tmp_path):
    cfg = RunConfig(agent=T + "SlowAgent", wall_timeout_s=6.0, episode_logs=True)
    rows = run_benchmark(town01_tiny()[:1], cfg, tmp_path, workers=1, progress=False)
    assert rows[0]["status"] == "Failed - crash: process timeout after 6 s"
    assert rows[0]["rc"] > 0.0 and rows[0]["distance_m"] > 0.0
    assert cli(["rescore", str(tmp_path)]) == 0


@pytest.mark.slow
def test_rescore_reproduces_results_byte_for_byte(tmp_path):
    out = tmp_path / "run"
    assert cli(["run", "--agent", "expert", "--tier", "tiny", "--towns", "Town01", "Town02", "--episode-logs",
                "--quiet", "--workers", "2", "--out", str(out)]) == 0
    logs = sorted((out / "episodes").glob("*.jsonl.gz"))
    assert len(logs) == 4 and not list((out / "episodes").glob(".*partial*"))
    lines = [json.loads(x) for x in gzip.open(logs[0], "rt")]
    assert "header" in lines[0] and "end" in lines[-1]
    step = lines[1]
    for key in ("time_s", "x_m", "y_m", "yaw_rad", "speed_mps", "sent", "applied", "instruction", "notice",
                "misleading_index", "collisions", "red_lights"):
        assert key in step
    assert cli(["rescore", str(out)]) == 0
    assert (out / "rescored.jsonl").read_bytes() == (out / "results.jsonl").read_bytes()
    # a changed log no longer reproduces its row
    rows = read_results(out / "results.jsonl")
    with gzip.open(logs[0], "wt") as f:
        for line in lines[:-20] + lines[-1:]:
            f.write(json.dumps(line) + "\n")
    assert cli(["rescore", str(out)]) == 1
    assert len(rows) == 4


# ------------------------------------------------------------------ the waypoint extension of the wire
class ConstWaypointsAgent:
    """Drives nowhere; exposes three predicted waypoints (ego frame) after each control."""

    name, access = "const_waypoints", "sensors"

    def reset(self, info):
        pass

    def act(self, obs):
        self.last_waypoints = [[2.0, 0.0], [4.0, 0.5], [6.0, 1.5]] if obs.step % 2 == 0 else [[float("nan"), 0.0]]
        self.last_notes = {"desired_raw_mps": 4.0, "p_done": 0.25} if obs.step % 2 == 0 else {"p": float("nan")}
        return 0.0, 0.2, 0.0


class MalformedWaypointsAgent:
    """Replaces its worker's packing to claim 3 waypoints and send one: the harness must reject it."""

    name, access = "malformed_waypoints", "sensors"

    def reset(self, info):
        pass

    def act(self, obs):
        import struct
        import sys

        worker = sys.modules["__main__"]  # the agent owns its process: it can rewrite the worker
        worker.pack_answer = lambda answer, agent: b"C" + struct.pack("<3d", 0.0, 0.0, 1.0) + bytes([3]) + \
            struct.pack("<2d", 1.0, 2.0)
        return 0.0, 0.0, 1.0


def test_the_harness_parses_and_bounds_the_waypoints_it_is_sent():
    import struct

    import numpy as np

    from langauto.agents.process import MAX_WAYPOINTS, parse_control

    control = struct.pack("<3d", 0.1, 0.5, 0.0)
    assert parse_control(control) == ((0.1, 0.5, 0.0), None, {})
    got, wp, notes = parse_control(control + bytes([2]) + struct.pack("<4d", 1.0, 0.0, 2.0, 0.5))
    assert got == (0.1, 0.5, 0.0) and wp.tolist() == [[1.0, 0.0], [2.0, 0.5]] and notes == {}
    # notes after the waypoints, or after a count of 0 (none)
    assert parse_control(control + bytes([0]) + b'{"desired_raw_mps": 6.5}') == ((0.1, 0.5, 0.0), None,
                                                                               {"desired_raw_mps": 6.5})
    assert parse_control(control + bytes([1]) + struct.pack("<2d", 1, 2) + b'{"p": 1}')[2] == {"p": 1.0}
    bad = [control[:-1], control + bytes([0]), control + bytes([2]) + struct.pack("<3d", 1, 2, 3),
           control + bytes([MAX_WAYPOINTS + 1]) + struct.pack(f"<{2 * MAX_WAYPOINTS + 2}d", *[1.0] * 22),
           control + bytes([1]) + struct.pack("<2d", float("nan"), 0.0),
           control + bytes([1]) + struct.pack("<2d", 1e9, 0.0), control + bytes([1]) + struct.pack("<2d", 1, 2) + b"x",
           control + bytes([0]) + b'{"p": NaN}', control + bytes([0]) + b'{"Bad Name": 1}', control + bytes([0]) + b"{}",
           control + bytes([0]) + b'{"p": "1"}', control + bytes([0]) + b"[1]"]
    for body in bad:
        with pytest.raises(ValueError):
            parse_control(body)
    assert np.isfinite(wp).all()


def test_waypoints_cross_the_process_boundary_as_plain_doubles():
    from langauto.agents import Observation
    from langauto.agents.process import AgentProcess

    agent = AgentProcess("tests.langauto.test_integrity:ConstWaypointsAgent")
    try:
        assert agent.act(Observation(0, 0.0, 0.0, "go")) == (0.0, 0.2, 0.0)
        assert agent.last_waypoints.tolist() == [[2.0, 0.0], [4.0, 0.5], [6.0, 1.5]]
        assert agent.last_notes == {"desired_raw_mps": 4.0, "p_done": 0.25}
        assert agent.act(Observation(1, 0.1, 0.0, "go")) == (0.0, 0.2, 0.0)
        assert agent.last_waypoints is None  # the worker sends no waypoints it cannot bound (a NaN here)
        assert agent.last_notes == {}  # nor notes that are not finite numbers
    finally:
        agent.close()


def test_a_malformed_waypoint_answer_fails_the_route():
    row, log = run_route(town01_tiny()[0], 0, RunConfig(agent=T.replace("agents_for_tests", "test_integrity") +
                                                          "MalformedWaypointsAgent"))
    assert row["status"].startswith("Failed - agent error: a malformed answer: a waypoint count of 3")
    assert len(log.steps) == 0
