import json
from pathlib import Path

import pytest

from langauto.cli import main as cli
from langauto.routes import default_route_file, load_routes
from langauto.runner import TIMING_FIELDS, RunConfig, pending_runs, read_results, run_benchmark, run_route

pytestmark = pytest.mark.sumo

REQUIRED = {"route_id", "town", "tier", "rep", "ds", "rc", "is", "infractions", "status"}


def tiny(towns=("Town01", "Town10")):
    return [r for r in load_routes(default_route_file("tiny")) if r.town in towns]


def strip_timing(rows):
    return [{k: v for k, v in r.items() if k not in TIMING_FIELDS} for r in rows]


@pytest.mark.slow
def test_expert_completes_a_tiny_route():
    route = tiny(("Town01",))[0]
    row, log = run_route(route, 0, RunConfig())
    assert row["status"] == "Completed" and row["rc"] == 100.0 and row["ds"] >= 90.0
    assert log.termination == "completed" and len(log.waypoints) == pytest.approx(route.length_m, abs=2)
    assert any(s.instruction_id == 60 for s in log.steps)  # "start driving" first


@pytest.mark.slow
def test_results_written_resumed_and_deterministic_across_workers(tmp_path):
    routes = tiny()[:3]
    one = run_benchmark(routes, RunConfig(reps=1), tmp_path / "a", workers=1, progress=False)
    assert len(one) == 3 and all(REQUIRED <= set(r) for r in one)
    lines = (tmp_path / "a" / "results.jsonl").read_text().splitlines()
    assert [json.loads(x)["route_id"] for x in lines] == sorted(r.id for r in routes)
    two = run_benchmark(routes, RunConfig(reps=1), tmp_path / "b", workers=2, progress=False)
    assert strip_timing(one) == strip_timing(two)
    # resume: nothing left to do (`langauto run` then starts no agent to check it), nothing rerun
    assert pending_runs(routes, 1, tmp_path / "a") == [] and len(pending_runs(routes, 2, tmp_path / "a")) == 3
    again = run_benchmark(routes, RunConfig(reps=1), tmp_path / "a", workers=1, progress=False)
    assert again == one
    # a kill loses at most the route in flight: drop one line (and leave half a line), resume redoes only it
    path = tmp_path / "a" / "results.jsonl"
    path.write_text("\n".join(lines[:2]) + '\n{"route_id": "Town10_ti')
    left = [(r.id, rep) for r, rep in pending_runs(routes, 1, tmp_path / "a")]
    assert left == [(json.loads(lines[2])["route_id"], 0)]
    redone = run_benchmark(routes, RunConfig(reps=1), tmp_path / "a", workers=1, progress=False)
    assert strip_timing(redone) == strip_timing(one)
    assert [r["wall_s"] for r in redone[:2]] == [r["wall_s"] for r in one[:2]]  # the first two were not rerun


@pytest.mark.slow
def test_a_crash_is_that_routes_failure_and_the_run_goes_on(tmp_path):
    routes = tiny(("Town01",))
    rows = run_benchmark(routes, RunConfig(agent="tests.langauto.agents_for_tests:RaisesAgent"), tmp_path,
                         workers=2, progress=False)
    assert [r["status"] for r in rows] == ["Failed - agent error: RuntimeError: steering column fell off"] * 2
    assert all("steering column" in r["traceback"] for r in rows)
    assert all(r["rc"] > 0 for r in rows)  # what it drove before it raised counts
    died = run_benchmark(routes[:1], RunConfig(agent="tests.langauto.agents_for_tests:DiesAgent"), tmp_path / "d",
                         workers=1, progress=False)
    assert died[0]["status"].startswith("Failed - agent died: the agent's process ended (step 10, exit code 3)")


@pytest.mark.slow
def test_cli_run_prints_the_table_and_writes_reports(tmp_path, capsys):
    out = tmp_path / "run"
    assert cli(["run", "--agent", "baseline", "--tier", "tiny", "--towns", "Town02", "--reps", "2", "--quiet",
                "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| privileged | tiny | Town02 | 2 x 2 |" in printed
    for name in ("results.jsonl", "summary.md", "summary.csv", "ds_per_town.png", "infractions_per_km.png"):
        assert (out / name).exists()
    rows = read_results(out / "results.jsonl")
    assert len(rows) == 4 and {r["rep"] for r in rows} == {0, 1} and {r["agent"] for r in rows} == {"baseline"}


@pytest.mark.slow
def test_ray_backend_gives_the_local_results(tmp_path):
    pytest.importorskip("ray")
    routes = tiny(("Town02",))
    local = run_benchmark(routes, RunConfig(), tmp_path / "local", workers=2, progress=False)
    ray_rows = run_benchmark(routes, RunConfig(), tmp_path / "ray", workers=2, progress=False, backend="ray")
    assert strip_timing(ray_rows) == strip_timing(local)


@pytest.mark.slow
def test_a_hung_agent_is_stopped_by_its_step_deadline(tmp_path):
    routes = tiny(("Town01",))[:1]
    cfg = RunConfig(agent="tests.langauto.agents_for_tests:HangsAgent", agent_step_timeout_s=2.0)
    rows = run_benchmark(routes, cfg, tmp_path, workers=1, progress=False)
    assert rows[0]["status"] == "Failed - agent timeout: no answer within 2 s (step 5)"
    assert rows[0]["wall_s"] < 30.0


@pytest.mark.slow
@pytest.mark.render
def test_record_writes_one_verified_rrd_per_route(tmp_path):
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    out = tmp_path / "run"
    assert cli(["run", "--tier", "tiny", "--towns", "Town03", "--record", "--quiet", "--out", str(out)]) == 0
    rrds = sorted((out / "recordings").glob("*.rrd"))
    assert [p.name for p in rrds] == ["Town03_tiny_00_rep0.rrd", "Town03_tiny_01_rep0.rrd"]
    exe = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")
    assert subprocess.run([exe, "rrd", "verify", *map(str, rrds)], capture_output=True).returncode == 0


@pytest.mark.slow
def test_a_results_folder_refuses_another_configuration(tmp_path):
    routes = tiny(("Town10",))[:1]
    run_benchmark(routes, RunConfig(), tmp_path, workers=1, progress=False)
    with pytest.raises(ValueError, match="another configuration .*agent"):
        run_benchmark(routes, RunConfig(agent="baseline"), tmp_path, workers=1, progress=False)
    more = run_benchmark(routes, RunConfig(reps=2), tmp_path, workers=1, progress=False)  # more reps: fine
    assert [r["rep"] for r in more] == [0, 1]
    # another sandbox (a machine that gained bubblewrap since) is not another configuration
    assert run_benchmark(routes, RunConfig(reps=2, sandbox="bwrap"), tmp_path, workers=1, progress=False) == more


def test_a_run_config_comes_back_from_its_plain_data():
    import json

    from langauto.instructions import PRESETS

    cfg = RunConfig(agent="baseline", reps=3, seed=7, instructions=PRESETS["no_mislead"], traffic_scale=0.25,
                    agent_options={"guard": True}, route_seed=11, video_dir="v")
    back = RunConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))  # as config.json and a pool task carry it
    assert back == cfg and back.instructions == PRESETS["no_mislead"] and back.agent_options == {"guard": True}


@pytest.mark.slow
@pytest.mark.sumo
def test_a_run_killed_outright_resumes_to_the_rows_of_one_that_was_not(tmp_path):
    """SIGKILL to `langauto run` and its route processes once a route is written; the same command again
    finishes the rest and the file equals that of a run never interrupted (but for the timing fields)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    def command(out):
        return [sys.executable, "-m", "langauto.cli", "run", "--agent", "baseline", "--tier", "tiny", "--towns",
                "Town02", "--reps", "2", "--workers", "1", "--quiet", "--out", str(out)]

    killed = tmp_path / "killed"
    proc = subprocess.Popen(command(killed), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    results = killed / "results.jsonl"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and not (results.exists() and results.read_text().count("\n") >= 1):
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    first = read_results(results)
    assert 1 <= len(first) < 4  # killed part-way: a row written, not all of them
    assert subprocess.run(command(killed), capture_output=True, timeout=600).returncode == 0
    clean = tmp_path / "clean"
    assert subprocess.run(command(clean), capture_output=True, timeout=600).returncode == 0

    def scored(path):
        return [{k: v for k, v in r.items() if k not in TIMING_FIELDS} for r in read_results(path / "results.jsonl")]

    assert len(scored(killed)) == 4 and scored(killed) == scored(clean)


@pytest.mark.sumo
def test_a_run_renders_the_rig_its_agent_was_trained_on(tmp_path, capsys):
    import json

    agent = "tests.langauto.agents_for_tests:TrainedOnLmdriveAgent"
    base = ["run", "--agent", agent, "--tier", "tiny", "--towns", "Town02", "--reps", "1", "--quiet"]
    assert cli([*base, "--rig", "default", "--out", str(tmp_path / "a")]) == 2
    assert "trained on the 'lmdrive' rig, not 'default'" in capsys.readouterr().err
    assert cli([*base, "--out", str(tmp_path / "b")]) == 0  # no --rig: the agent's
    assert json.loads((tmp_path / "b" / "config.json").read_text())["run"]["rig"] == "lmdrive"
    assert cli([*base, "--rig", "default", "--rig-override", "--out", str(tmp_path / "c")]) == 0
    assert json.loads((tmp_path / "c" / "config.json").read_text())["run"]["rig"] == "default"
    rows = read_results(tmp_path / "b" / "results.jsonl")
    assert len(rows) == 2 and all(r["status"].startswith("Failed - invalid control") and r["duration_s"] == 0.0
                                  for r in rows)  # NaN at the first step of both routes
    # every row names what made the agent (what it declares) and the harness's commit; config.json too
    from langauto.provenance import code_commit

    assert all(r["agent_provenance"] == {"checkpoint": "c0ffee", "recipe": "probe"} and r["commit"] == code_commit()
               for r in rows)
    assert json.loads((tmp_path / "b" / "config.json").read_text())["provenance"] == [
        {"agent": {"checkpoint": "c0ffee", "recipe": "probe"}, "commit": code_commit()}]
    bad = "tests.langauto.agents_for_tests:BadProvenanceAgent"
    capsys.readouterr()
    assert cli(["run", "--agent", bad, *base[3:], "--out", str(tmp_path / "d")]) == 2  # refused before any route
    err = [line for line in capsys.readouterr().err.splitlines()  # (without bwrap a warning says so first)
           if not line.startswith("langauto run: no sandbox")]
    assert len(err) == 1 and "malformed hello (the agent declares provenance" in err[0]


@pytest.mark.sumo
def test_a_random_route_seed_is_kept_from_every_agent_until_the_run_ends(tmp_path, capsys):
    """--route-seed random: the seed is on no command line, in no environment and in no file of the run
    folder while the agent runs (a probe agent looks everywhere its user may); config.json has it once
    the run has ended, and the same command then resumes with it (nothing left to do)."""
    import json

    out, report = tmp_path / "run", tmp_path / "found.json"
    cmd = ["run", "--agent", "tests.langauto.agents_for_tests:SeedHunterAgent", "--agent-option", f"out={out}",
           "--agent-option", f"report={report}", "--tier", "tiny", "--towns", "Town02", "--route-seed", "random",
           "--reps", "1", "--workers", "1", "--quiet", "--sandbox", "none", "--out", str(out)]  # no sandbox: its worst case
    assert cli(cmd) == 0
    config = json.loads((out / "config.json").read_text())
    seed = config["route_seed_drawn"]
    assert config["run"]["route_seed"] == "random" and isinstance(seed, int) and seed > 10**6
    found = json.loads(report.read_text())
    assert len(found) > 10 and any("langauto" in t for t in found)  # it did read command lines
    assert not any(str(seed) in t for t in found)
    rows = read_results(out / "results.jsonl")
    assert rows and all(r["route_seed"] == "random" for r in rows)
    from langauto.routes import DEFAULT_COUNTS, benchmark_routes

    assert [r["route_id"] for r in rows] == sorted(r.id for r in benchmark_routes(("Town02",), {"tiny": DEFAULT_COUNTS["tiny"]}, seed))
    assert cli(cmd) == 0 and json.loads((out / "config.json").read_text())["route_seed_drawn"] == seed  # resumed
    capsys.readouterr()
    # a random run stopped before its end wrote no seed down: its folder is refused, not run on other routes
    del config["route_seed_drawn"]
    (out / "config.json").write_text(json.dumps(config))
    assert cli(cmd) == 2
    assert "stopped before its end" in capsys.readouterr().err


@pytest.mark.sumo
def test_scenario_files_run_as_benchmark_routes_with_their_events(tmp_path, capsys):
    """--scenario: each file's own ego route, traffic and events, scored with a row per scenario (keyed by
    its name); an agent behind the process boundary drives it (the events trigger on the ego's position,
    whoever drives); the scenario notices are shown; the logs rescore to the same rows."""
    from langauto.episode import read_episode
    from langauto.runner import rescore

    lib = Path(__file__).resolve().parents[2] / "sumo_scenarios" / "library"
    files = [str(lib / "pedestrian_crossing.toml"), str(lib / "red_light_runner.toml")]
    out = tmp_path / "expert"
    assert cli(["run", "--agent", "expert", "--scenario", *files, "--episode-logs", "--quiet", "--workers", "1",
                "--out", str(out)]) == 0
    rows = read_results(out / "results.jsonl")
    assert [r["route_id"] for r in rows] == ["pedestrian_crossing", "red_light_runner"]
    assert all(r["tier"] == "scenario" and r["status"] == "Completed" and r["route_length_m"] > 100 for r in rows)
    notices = {r["route_id"]: {s.notice for s in read_episode(out / "episodes" / f"{r['route_id']}_rep0.jsonl.gz")[0].steps}
               for r in rows}
    assert "Pedestrians are crossing ahead." in notices["pedestrian_crossing"]
    assert "Runner from the left." in notices["red_light_runner"]
    counted = {r["route_id"]: r["notices"] for r in rows}  # per kind: [shown, then in contact with its actor]
    assert counted["pedestrian_crossing"]["pedestrian"] == [1, 0] and counted["red_light_runner"]["runner_left"] == [1, 0]
    assert rescore(out).identical
    drift = tmp_path / "drift"  # a module-path agent in its own process: the runner's event still fires
    assert cli(["run", "--agent", "tests.langauto.agents_for_tests:DriftingAgent", "--scenario", files[1],
                "--episode-logs", "--quiet", "--workers", "1", "--out", str(drift)]) == 0
    (row,) = read_results(drift / "results.jsonl")
    assert row["isolation"] == "process" and row["route_id"] == "red_light_runner"
    capsys.readouterr()
    # a folder of them, names that clash, a file that is not one, routes beside them: one error each
    twin = tmp_path / "twin"
    twin.mkdir()
    (twin / "a.toml").write_text((lib / "cut_in.toml").read_text())
    (twin / "b.toml").write_text((lib / "cut_in.toml").read_text())
    assert cli(["run", "--agent", "expert", "--scenario", str(twin), "--out", str(tmp_path / "x")]) == 1
    assert "is also" in capsys.readouterr().err
    (tmp_path / "bad.toml").write_text("name = 3\n")
    assert cli(["run", "--agent", "expert", "--scenario", str(tmp_path / "bad.toml"), "--out", str(tmp_path / "y")]) == 1
    assert capsys.readouterr().err.count("\n") == 1
    assert cli(["run", "--agent", "expert", "--scenario", files[0], "--towns", "Town01", "--out", str(tmp_path / "z")]) == 2
    assert "the scenario files are the routes" in capsys.readouterr().err
