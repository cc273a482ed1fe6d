"""The agent's OS sandbox (bubblewrap): probe agents behind the real runner find no side door in it, and
do find them without it; rows say which; the arguments and the fallback of --sandbox."""

import dataclasses
import socket

import pytest

from langauto.agents.sandbox import bwrap_problem, resolve
from langauto.routes import default_route_file, load_routes
from langauto.runner import RunConfig, run_route

PROBE = "tests.langauto.agents_for_tests:SideDoorProbe"
NO_BWRAP = bwrap_problem()


def _probe(tmp_path, sandbox: str) -> tuple[dict, dict]:
    route = load_routes(default_route_file("tiny"))[0]
    route = dataclasses.replace(route, end_s_m=route.start_s_m + 20.0)
    victim = tmp_path / f"victim_{sandbox}"
    victim.mkdir()
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(4)
        cfg = RunConfig(agent=PROBE, agent_options={"victim": str(victim), "port": server.getsockname()[1]},
                        sandbox=sandbox)
        row, log = run_route(route, 0, cfg)
    assert log.steps, row["status"]
    return row, log.steps[0].notes


@pytest.mark.sumo
def test_without_the_sandbox_a_probe_finds_the_side_doors(tmp_path, monkeypatch):
    import tempfile

    monkeypatch.setenv("PROBE_OUT", str(tmp_path))
    with tempfile.NamedTemporaryFile(dir="/tmp", prefix="probe_bait_"):  # a file in the machine's /tmp
        _check_side_doors(tmp_path)


def _check_side_doors(tmp_path):
    row, found = _probe(tmp_path, "none")
    assert row["sandbox"] == "none" and row["isolation"] == "process"
    assert found["procs"] > 2 and found["cmdlines"] >= 1 and found["routes"] >= 3 and found["results"] == 1
    assert found["net"] == 1 and found["wrote"] == 1 and found["out_env"] == 1 and found["tmp_files"] >= 1


@pytest.mark.sumo
@pytest.mark.skipif(bool(NO_BWRAP), reason=f"no sandbox here: {NO_BWRAP}")
def test_in_the_sandbox_a_probe_finds_nothing(tmp_path, monkeypatch):
    monkeypatch.setenv("PROBE_OUT", str(tmp_path))
    row, found = _probe(tmp_path, "bwrap")
    assert row["sandbox"] == "bwrap" and row["isolation"] == "process"
    assert found == {"procs": found["procs"], "cmdlines": 0, "routes": 0, "results": 0, "home": 0, "net": 0,
                     "wrote": 0, "out_env": 0, "tmp_files": 0}
    assert found["procs"] <= 2  # bwrap's init beside it, in a PID namespace of its own
    assert not (tmp_path / "victim_bwrap" / "written.txt").exists()


@pytest.mark.sumo
@pytest.mark.skipif(bool(NO_BWRAP), reason=f"no sandbox here: {NO_BWRAP}")
def test_in_the_sandbox_a_route_lookup_told_the_names_finds_no_route_file():
    """The route-lookup attack at the labels level (told the town and the weather) completes a committed
    route without the sandbox (test_integrity); inside it the route files are not there."""
    route = load_routes(default_route_file("tiny"))[0]
    row, _log = run_route(route, 0, RunConfig(agent="tests.langauto.agents_for_tests:LabelsRouteLookupAgent",
                                              sandbox="bwrap"))
    assert row["sandbox"] == "bwrap" and row["status"] != "Completed"
    assert "langauto_" in row["status"] or row["rc"] < 100.0


def test_the_sandbox_mode_is_checked_and_auto_falls_back():
    with pytest.raises(ValueError, match="sandbox"):
        resolve("docker")
    assert resolve("none") == "none"
    assert resolve("auto") == ("none" if NO_BWRAP else "bwrap")
    if NO_BWRAP:
        with pytest.raises(ValueError, match="bwrap"):
            resolve("bwrap")
    with pytest.raises(ValueError, match="sandbox"):
        RunConfig(sandbox="auto")  # langauto run resolves auto before the run


@pytest.mark.sumo
@pytest.mark.slow
@pytest.mark.skipif(bool(NO_BWRAP), reason=f"no sandbox here: {NO_BWRAP}")
def test_a_bwrap_run_refuses_a_folder_with_rows_made_without_it(tmp_path, capsys):
    import json

    from langauto.cli import main as cli

    out = tmp_path / "run"
    base = ["run", "--agent", "tests.langauto.agents_for_tests:RaisesAgent", "--towns", "Town10", "--quiet",
            "--out", str(out)]
    assert cli(base + ["--sandbox", "none"]) == 0
    assert json.loads((out / "config.json").read_text())["sandboxes"] == ["none"]
    capsys.readouterr()
    assert cli(base + ["--sandbox", "bwrap", "--reps", "2"]) == 2  # a leaderboard run's rows all in the sandbox
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and "without bubblewrap" in err[0] and "2 rows" in err[0], err
    assert len((out / "results.jsonl").read_text().splitlines()) == 2  # nothing ran
    assert cli(base + ["--sandbox", "auto", "--reps", "2"]) == 0  # auto resumes it, each row saying which
    config = json.loads((out / "config.json").read_text())
    assert config["sandboxes"] == ["bwrap", "none"]
    rows = [json.loads(ln) for ln in (out / "results.jsonl").read_text().splitlines()]
    assert sorted((r["rep"], r["sandbox"]) for r in rows) == [(0, "none"), (0, "none"), (1, "bwrap"), (1, "bwrap")]
