"""A bring-your-own OpenDRIVE map made in the test goes through build, stats, routes, run, collect and render.

The map: a netgenerate grid (4 x 4, two lanes, guessed lights) written as OpenDRIVE by netconvert,
under a file name with a space in it, so ids and output names must be made safe.
"""

import json
import os
import re
from pathlib import Path

import pytest

from langauto.cli import main as cli
from towns.compile import run_tool

pytestmark = pytest.mark.sumo


def _grid_xodr(folder: Path, name: str, number: int) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    run_tool("netgenerate", ["--grid", "--grid.number", str(number), "--grid.length", "120",
                             "--default.lanenumber", "2", "--tls.guess", "true", "--output-file", "grid.net.xml"], folder)
    run_tool("netconvert", ["--sumo-net-file", "grid.net.xml", "--opendrive-output", name], folder)
    (folder / "grid.net.xml").unlink()
    return folder / name


@pytest.fixture(scope="module")
def xodr(tmp_path_factory):
    return _grid_xodr(tmp_path_factory.mktemp("byo_src"), "my map.xodr", 4)


def test_build_guesses_pedestrian_features_and_our_light_cycle(xodr, tmp_path, capsys):
    assert cli(["towns", "build", str(xodr), "--out", str(tmp_path)]) == 0
    net = tmp_path / "my_map.net.xml"
    assert net.exists() and str(tmp_path) in capsys.readouterr().out
    text = net.read_text()
    assert 'function="crossing"' in text and 'function="walkingarea"' in text
    cycles = {sum(float(d) for d in re.findall(r'duration="([\d.]+)"', m))
              for m in re.findall(r"<tlLogic.*?</tlLogic>", text, re.S)}
    assert cycles == {40.0}


def test_stats_name_the_map_not_its_path(xodr, capsys):
    assert cli(["towns", "stats", "--json", "--net", str(xodr)]) == 0
    row = json.loads(capsys.readouterr().out)[0]
    assert row["town"] == "my_map" and row["ours"]["signalised"] == 12 and row["ours"]["crossings"] > 0


def test_a_different_map_under_the_same_name_is_rebuilt(xodr, tmp_path):
    other = _grid_xodr(tmp_path / "other", "my map.xodr", 3)
    out = tmp_path / "out"
    assert cli(["towns", "build", str(xodr), "--out", str(out)]) == 0
    first = (out / "my_map.net.xml").read_bytes()
    assert cli(["towns", "build", str(other), "--out", str(out)]) == 0
    assert (out / "my_map.net.xml").read_bytes() != first


def test_a_failed_conversion_leaves_nothing_behind(tmp_path, capsys):
    bad = tmp_path / "broken.xodr"
    bad.write_text("<OpenDRIVE><header/><road id='1' length='x' junction='-1'/></OpenDRIVE>")
    assert cli(["towns", "build", str(bad)]) == 1
    assert "netconvert failed" in capsys.readouterr().err
    cache = Path(os.environ["XDG_CACHE_HOME"]) / "langauto" / "opendrive"
    assert not [p for p in cache.iterdir() if "broken" in p.name] if cache.exists() else True


def test_scenario_on_the_map(xodr, tmp_path, capsys):
    (tmp_path / "s.toml").write_text(f'net = "{xodr}"\nseed = 1\nduration_s = 20\n[traffic]\nvehicles = 10\n'
                                     '[pedestrians]\ncount = 10\n')
    assert cli(["scenario", "check", str(tmp_path / "s.toml")]) == 0
    assert "ok:" in capsys.readouterr().out


@pytest.mark.slow
def test_routes_run_and_collect_on_the_map(xodr, tmp_path, capsys):
    routes = tmp_path / "routes.json"
    assert cli(["routes", "make", "--towns", str(xodr), "--tier", "tiny", "--count", "2", "--out", str(routes)]) == 0
    data = json.loads(routes.read_text())
    assert [r["id"] for r in data] == ["my_map_tiny_00", "my_map_tiny_01"]
    assert all(r["town"] == str(xodr) for r in data)
    out = tmp_path / "run"
    assert cli(["run", "--agent", "expert", "--routes", str(routes), "--reps", "1", "--workers", "2", "--quiet",
                "--pedestrians", "5", "--out", str(out)]) == 0
    rows = [json.loads(ln) for ln in (out / "results.jsonl").read_text().splitlines()]
    assert len(rows) == 2 and all(r["status"] != "Failed" and not r.get("traceback") for r in rows), rows
    assert all(r["infractions"].get("red_light", 0) == 0 for r in rows), rows  # stop lines found on this map too
    assert all(r["rc"] > 50 for r in rows), rows
    data_dir = tmp_path / "data"
    assert cli(["collect", "--routes", str(routes), "--max-frames", "15", "--workers", "1", "--quiet",
                "--out", str(data_dir)]) == 0
    assert sorted(p.name for p in data_dir.iterdir() if p.is_dir()) == ["my_map_tiny_00", "my_map_tiny_01"]


@pytest.mark.render
def test_render_town_accepts_the_map(xodr, tmp_path, capsys):
    out = tmp_path / "sheet.png"
    assert cli(["render", "--town", str(xodr), "--step", "3", "--out", str(out)]) == 0
    assert out.exists()
