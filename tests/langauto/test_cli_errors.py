"""The command line's error boundary, table-driven: every subcommand, bad options and bad files.

Each case must end in exactly one ``error:`` line on stderr (one per file for ``scenario check``),
exit 2 for a wrong command line and 1 for bad input, and never print a traceback (unless --debug).
"""

import json
import os

import pytest

from langauto.cli import main as cli

pytestmark = pytest.mark.sumo  # some cases resolve a town (netconvert, cached per session)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad_inputs")
    (d / "empty.json").write_text("")
    (d / "binary.bin").write_bytes(bytes(range(256)) * 4)
    (d / "latin1.toml").write_bytes('town = "Town01"\nname = "caf\xe9"\n'.encode("latin-1"))
    (d / "deep.toml").write_text("a = " + "[" * 5000 + "]" * 5000 + "\n")
    (d / "deep_table.toml").write_text("a = " + "{b = " * 3000 + "1" + "}" * 3000 + "\n")
    (d / "huge.toml").write_text('town = "Town01"\n' + "# padding\n" * 220_000)
    (d / "good.toml").write_text('town = "Town01"\nseed = 1\nduration_s = 10\n')
    (d / "bad.toml").write_text('town = "Town01"\nduration_s = -1\n')
    (d / "deep.json").write_text("[" * 100_000 + "]" * 100_000)
    (d / "object.json").write_text(json.dumps({"routes": []}))
    (d / "ints.json").write_text("[1, 2, 3]")
    (d / "noedges.json").write_text(json.dumps([{"id": "r", "town": "Town01", "tier": "tiny", "edges": "abc",
                                                 "start_s_m": 0, "end_s_m": 10, "weather": "ClearNoon"}]))
    (d / "badid.json").write_text(json.dumps([{"id": "/abs/x", "town": "Town01", "tier": "tiny", "edges": ["a"],
                                               "start_s_m": 0, "end_s_m": 10, "weather": "ClearNoon"}]))
    (d / "badtown.json").write_text(json.dumps([{"id": "r", "town": "Town99", "tier": "tiny", "edges": ["a"],
                                                 "start_s_m": 0, "end_s_m": 10, "weather": "ClearNoon"}]))
    (d / "badck").mkdir()  # a checkpoint whose weights are not a torch file
    (d / "badck" / "weights.pt").write_text("garbage")
    from bevdriver.agent import DEFAULT_CHECKPOINT
    (d / "badck" / "config.json").write_text((DEFAULT_CHECKPOINT / "config.json").read_text())
    (d / "badck" / "llm").symlink_to(DEFAULT_CHECKPOINT / "llm")
    (d / "a_file").write_text("x")
    (d / "notnet.net.xml").write_text("<routes><vehicle id='v'/></routes>")
    (d / "nolocation.net.xml").write_text("<net><edge id='x'/></net>")
    (d / "folder.net.xml").mkdir()
    (d / "notxodr.xodr").write_text("<net><location/></net>")
    (d / "broken.xodr").write_text("<OpenDRIVE><header/><road id='1' junction='-1' length='x'/></OpenDRIVE>")
    (d / "scenario_bad_net.toml").write_text('net = "notnet.net.xml"\n')
    (d / "rundir").mkdir()
    (d / "notlog.jsonl").write_text("hello\n")
    (d / "nohead.jsonl").write_text('{"step": 1}\n')
    (d / "binary.jsonl.gz").write_bytes(bytes(range(256)))
    (d / "nosteps.jsonl").write_text('{"header": {"route_id": "r"}, "meta": {}}\n')
    (d / "fake.rrd").write_bytes(b"RRF2")
    header = {"route_id": "r", "town": "Town01", "tier": "tiny", "rep": 0, "seed": 1, "dt_s": 0.1,
              "waypoints": [[0, 0], [1, 0]], "route_edges": ["a"]}
    step = {"step": 1, "x_m": 0.0, "y_m": 0.0, "speed_mps": 0.0, "edge_id": "a", "on_road": True}
    for name, h, st in (("badtype", header, {**step, "instruction": 5}), ("nanpos", header, {**step, "x_m": float("nan")}),
                        ("zerodt", {**header, "dt_s": 0}, step), ("extrakey", {**header, "colour": 1}, step),
                        ("badend", header, {"end": [1]})):
        (d / f"{name}.jsonl").write_text(json.dumps({"header": h, "meta": {}}) + "\n" + json.dumps(st) + "\n")
    for name, results, config in (("badrow", "{}\n", None), ("badconfig", "", "[]")):
        (d / name).mkdir()
        (d / name / "results.jsonl").write_text(results)
        if config is not None:
            (d / name / "config.json").write_text(config)
    return d


# (argv with {d} for the fixture folder, exit code, a phrase the error line must hold)
CASES = [
    ([], 2, "required"),
    (["nosuch"], 2, "invalid choice"),
    # towns
    (["towns", "build", ""], 2, "empty town name"),
    (["towns", "build", "Town09"], 2, "neither a town"),
    (["towns", "build", "{d}/absent.net.xml"], 2, "no such network file"),
    (["towns", "build", "{d}/folder.net.xml"], 2, "is a folder"),
    (["towns", "build", "{d}/notnet.net.xml"], 2, "root element <net>"),
    (["towns", "build", "{d}/nolocation.net.xml"], 2, "no <location>"),
    (["towns", "build", "Town01", "--all"], 2, "not both"),
    (["towns", "build", "--opendrive", "{d}/absent.xodr"], 2, "no such file"),
    (["towns", "build", "--opendrive", "{d}/notxodr.xodr"], 1, "root element <OpenDRIVE>"),
    (["towns", "build", "{d}/broken.xodr"], 1, "netconvert failed"),
    (["towns", "build", "Town02", "--out", "{d}/a_file"], 2, "is a file"),
    (["towns", "build", "Town02", "--out", "{d}/a_file/sub"], 2, "is a file, not a folder"),
    (["towns", "stats", "--net", "{d}/notnet.net.xml"], 2, "not a SUMO network"),
    (["towns", "stats", "--net", "Town9"], 2, "neither a town"),
    (["towns", "scene", "Town02", "--out", "{d}/scene.txt"], 2, ".glb"),
    (["towns", "scene", "nowhere"], 2, "neither a town"),
    # routes
    (["routes", "make", "--count", "0"], 2, "--count"),
    (["routes", "make", "--count", "-1"], 2, "--count"),
    (["routes", "make", "--count", "two"], 2, "--count"),
    (["routes", "make", "--seed", "-1"], 2, "--seed"),
    (["routes", "make", "--towns", "Town09"], 2, "--towns"),
    (["routes", "make", "--out", "{d}/a_file"], 2, "is a file"),
    (["routes", "make", "--tier", "tiny", "--out", "{d}/rundir"], 2, "is a folder"),
    (["routes", "show", "{d}/absent.json"], 2, "no such file"),
    (["routes", "show", "{d}/rundir"], 2, "is a folder"),
    (["routes", "show", "{d}/empty.json"], 1, "empty file"),
    (["routes", "show", "{d}/binary.bin"], 1, "UTF-8"),
    (["routes", "show", "{d}/deep.json"], 1, "not a route file"),
    (["routes", "show", "{d}/object.json"], 1, "JSON list"),
    (["routes", "show", "{d}/ints.json"], 1, "JSON object"),
    (["routes", "show", "{d}/noedges.json"], 1, "'edges'"),
    (["routes", "show", "{d}/badid.json"], 1, "ids may hold"),
    # run
    (["collect", "--out", "{d}/c", "--disturb-steer", "-0.1"], 2, "--disturb-steer"),
    (["collect", "--out", "{d}/c", "--disturb-min-fraction", "0"], 2, "--disturb-min-fraction"),
    (["collect", "--out", "{d}/c", "--disturb-every-s", "nan"], 2, "finite"),
    (["run", "--out", "{d}/o", "--reps", "0"], 2, "--reps"),
    (["run", "--out", "{d}/o", "--reps", "-1"], 2, "--reps"),
    (["run", "--out", "{d}/o", "--workers", "0"], 2, "--workers"),
    (["run", "--out", "{d}/o", "--workers", "-1"], 2, "--workers"),
    (["run", "--out", "{d}/o", "--traffic-scale", "-1"], 2, "--traffic-scale"),
    (["run", "--out", "{d}/o", "--traffic-scale", "nan"], 2, "finite"),
    (["run", "--out", "{d}/o", "--pedestrians", "-5"], 2, "--pedestrians"),
    (["run", "--out", "{d}/o", "--seed", "x"], 2, "--seed"),
    (["run", "--out", "{d}/o", "--route-seed", "-1"], 2, "--route-seed"),
    (["run", "--out", "{d}/o", "--route-seed", "sometimes"], 2, "expected 'random' or an integer"),
    (["run", "--out", "{d}/o", "--agent-step-timeout-s", "0"], 2, "--agent-step-timeout-s"),
    (["run", "--out", "{d}/o", "--agent-first-step-timeout-s", "-1"], 2, "--agent-first-step-timeout-s"),
    (["run", "--out", "{d}/o", "--wall-timeout-s", "inf"], 2, "--wall-timeout-s"),
    (["run", "--out", "{d}/o", "--agent-option", "noequals"], 2, "KEY=VALUE"),
    (["run", "--out", "{d}/o", "--agent-option", "1x=2"], 2, "KEY=VALUE"),
    (["run", "--out", "{d}/o", "--checkpoint", "{d}/absent"], 2, "no such folder"),
    (["run", "--out", "{d}/a_file"], 2, "is a file"),
    (["run", "--out", "{d}/a_file/sub"], 2, "not a folder"),
    (["run", "--out", "{d}/o", "--routes", "{d}/binary.bin"], 1, "UTF-8"),
    (["run", "--out", "{d}/o", "--routes", "{d}/absent.json"], 2, "no such file"),
    (["run", "--out", "{d}/o", "--agent", "bad name"], 2, "unknown agent"),
    (["run", "--out", "{d}/o", "--agent", "nosuch.module:Agent", "--towns", "Town01"], 2, "cannot import"),
    (["run", "--out", "{d}/o", "--agent", "tests.langauto.agents_for_tests:NoSuchAgent", "--towns", "Town01"], 2,
     "no class"),
    (["run", "--out", "{d}/o", "--address", "ray://x:1"], 2, "--backend ray"),
    (["run", "--out", "{d}/o", "--routes", "{d}/badtown.json"], 1, "route r: town: 'Town99' is neither a town"),
    (["run", "--out", "{d}/o", "--towns", "Town01", "--agent-option", "nosuch=1"], 2,
     "the agent 'expert' does not start: TypeError"),
    (["run", "--out", "{d}/o", "--towns", "Town01", "--agent", "bevdriver", "--agent-option", "nosuch=1"], 2,
     "the agent 'bevdriver' does not start: starting: TypeError"),
    (["run", "--out", "{d}/o", "--towns", "Town01", "--agent", "bevdriver", "--agent-option", "guard=yes"], 2,
     "the agent 'bevdriver' does not start: starting: ValueError: guard:"),
    (["run", "--out", "{d}/o", "--towns", "Town01", "--agent", "bevdriver", "--agent-option",
      'guard={"look_m": -1}'], 2, "the agent 'bevdriver' does not start: starting: ValueError"),
    (["run", "--out", "{d}/o", "--towns", "Town01", "--agent", "bevdriver", "--agent-option",
      'guard={"nosuch": 1}'], 2, "nosuch"),
    (["run", "--out", "{d}/o", "--towns", "Town01", "--agent", "bevdriver", "--checkpoint", "{d}/badck"], 2,
     "badck/weights.pt: not a readable torch file"),
    (["run", "--out", "{d}/o", "--towns", "Town09"], 2, "--towns"),
    (["run", "--out", "{d}/o", "--tier", "huge"], 2, "--tier"),
    (["run", "--out", "{d}/o", "--routes", "{d}/a_file", "--route-seed", "3"], 2, "not both"),
    (["run", "--out", "{d}/o", "--video", "yes"], 2, "unrecognized arguments"),
    # video
    (["video"], 2, "required"),
    (["video", "{d}/absent.jsonl.gz"], 2, "no such file"),
    (["video", "{d}/rundir"], 2, "is a folder"),
    (["video", "{d}/a_file"], 2, "expected an episode log"),
    (["video", "{d}/notlog.jsonl", "--out", "{d}/v.avi"], 2, ".mp4"),
    (["video", "{d}/notlog.jsonl", "--out", "{d}/rundir"], 2, "is a folder"),
    (["video", "{d}/notlog.jsonl"], 1, "not an episode log"),
    (["video", "{d}/nohead.jsonl"], 1, "no header line"),
    (["video", "{d}/binary.jsonl.gz"], 1, "gzip"),
    (["video", "{d}/nosteps.jsonl"], 1, "not an episode log"),
    (["video", "{d}/fake.rrd"], 1, "Failed to read RRD"),
    (["video", "{d}/badtype.jsonl"], 1, "line 2: field 'instruction': expected str"),
    (["video", "{d}/nanpos.jsonl"], 1, "line 2: field 'x_m': expected float"),
    (["video", "{d}/zerodt.jsonl"], 1, "'dt_s' > 0"),
    (["video", "{d}/extrakey.jsonl"], 1, "unknown field 'colour'"),
    (["video", "{d}/badend.jsonl"], 1, "line 2: expected a step object or an end object"),
    (["rescore", "{d}/badrow"], 1, "results.jsonl: line 1: expected a result row"),
    (["run", "--out", "{d}/badconfig", "--towns", "Town01"], 1, "config.json: expected a JSON object"),
    # rescore
    (["rescore", "{d}/absent"], 2, "no such folder"),
    (["rescore", "{d}/rundir"], 2, "no results.jsonl"),
    # collect
    (["collect", "--out", "{d}/c", "--count", "0"], 2, "--count"),
    (["collect", "--out", "{d}/c", "--max-frames", "0"], 2, "--max-frames"),
    (["collect", "--out", "{d}/c", "--workers", "0"], 2, "--workers"),
    (["collect", "--out", "{d}/a_file"], 2, "is a file"),
    (["collect", "--out", "{d}/c", "--routes", "{d}/absent.json"], 2, "no such file"),
    (["collect", "--out", "{d}/c", "--routes", "{d}/empty.json"], 1, "empty file"),
    (["collect", "--out", "{d}/c", "--towns", "Town05"], 2, "held out"),
    # scenario check: every file its own verdict
    (["scenario", "check", "{d}/absent.toml"], 1, "readable TOML file"),
    (["scenario", "check", "{d}/rundir"], 1, "not a folder"),
    (["scenario", "check", "{d}/binary.bin"], 1, "binary data"),
    (["scenario", "check", "{d}/latin1.toml"], 1, "UTF-8"),
    (["scenario", "check", "{d}/deep.toml"], 1, "nested at most"),
    (["scenario", "check", "{d}/deep_table.toml"], 1, "nested at most"),
    (["scenario", "check", "{d}/huge.toml"], 1, "at most 1 MiB"),
    (["scenario", "check", "{d}/scenario_bad_net.toml"], 1, "root element <net>"),
    # demo
    (["demo", "--scenario", "{d}/absent.toml"], 2, "no such file"),
    (["demo", "--scenario", "{d}/binary.bin"], 1, "binary data"),
    (["demo", "--record", "{d}/demo.txt"], 2, ".rrd"),
    # render
    (["render", "--weather", "NoSuchWeather"], 2, "unknown weather"),
    (["render", "--step", "-5"], 2, "--step"),
    (["render", "--out", "{d}/rundir"], 2, "is a folder"),
    (["render", "--out", "{d}/sheet.jpg"], 2, ".png"),
    (["render", "--scenario", "{d}/binary.bin", "--out", "{d}/s.png"], 1, "binary data"),
    (["render", "--town", "Town09"], 2, "neither a town"),
    (["render", "--town", "Town02", "--step", "500", "--out", "{d}/s.png"], 1, "past the end"),
    (["render", "--record", "{d}/x.mp4"], 2, ".rrd"),
]


# the cases that start BEVDriver's agent (its model loads, a few seconds each) are not in the quick tier
SLOW_CASES = [pytest.param(*c, marks=pytest.mark.slow) if "bevdriver" in c[0] else c for c in CASES]


@pytest.mark.parametrize("argv,code,phrase", SLOW_CASES, ids=[" ".join(c[0])[:70] or "<none>" for c in CASES])
def test_bad_command_line_is_one_error_line(argv, code, phrase, files, capsys):
    argv = [a.replace("{d}", str(files)) for a in argv]
    assert cli(argv) == code
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert "Traceback" not in err, err
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert phrase in lines[0], lines[0]
    assert not (files / "o").exists() and not (files / "c").exists()  # nothing half-done


def test_several_files_each_get_a_verdict(files, capsys):
    names = ["good.toml", "binary.bin", "bad.toml", "latin1.toml", "good.toml"]
    assert cli(["scenario", "check", *(str(files / n) for n in names)]) == 1
    out, err = capsys.readouterr()
    assert out.count("ok: ") == 2 and "2 of 5 files ok" in out
    errors = [ln for ln in err.splitlines() if ln.startswith("error: ")]
    assert len(errors) == 3 and "Traceback" not in err
    assert [n for n in names if n != "good.toml"] == [next(n for n in names if n in e) for e in errors]


def test_debug_adds_the_traceback(files, capsys):
    assert cli(["--debug", "routes", "show", str(files / "empty.json")]) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err and err.strip().splitlines()[-1].startswith("error: ")
    assert cli(["routes", "show", str(files / "empty.json"), "--debug"]) == 1
    assert "Traceback" in capsys.readouterr().err


def test_unwritable_out_is_refused(tmp_path, capsys):
    import subprocess

    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    immutable = False
    if os.geteuid() == 0:  # root writes through modes: an immutable folder (ext4's chattr +i) stops root too
        immutable = subprocess.run(["chattr", "+i", str(locked)], capture_output=True).returncode == 0
        if not immutable:
            pytest.skip("running as root on a file system without immutable folders")
    try:
        assert cli(["run", "--out", str(locked / "o")]) == 2
        assert "not writable" in capsys.readouterr().err
    finally:
        if immutable:
            subprocess.run(["chattr", "-i", str(locked)], check=True)


def test_console_script_prints_one_line(files):
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "langauto.cli", "render", "--weather", "Sunny"], capture_output=True,
                         text=True)
    assert out.returncode == 2 and out.stderr.count("\n") == 1 and out.stderr.startswith("error: ")
