import json
import subprocess
import sys
from pathlib import Path

import pytest

from langauto.cli import main as cli

pytestmark = pytest.mark.sumo


@pytest.mark.slow
def test_towns_stats_json_covers_all_towns_within_targets(capsys):
    assert cli(["towns", "stats", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["town"] for r in rows] == ["Town01", "Town02", "Town03", "Town04", "Town05", "Town06", "Town07",
                                         "Town10"]
    assert all(r["failures"] == [] for r in rows)
    assert rows[2]["ours"]["roundabouts"] >= 1


def test_towns_stats_table(capsys):
    assert cli(["towns", "stats", "--net", "Town02"]) == 0
    out = capsys.readouterr().out
    assert "Town02" in out and "ok" in out and "10/8" in out


def test_towns_build_out(tmp_path, capsys):
    assert cli(["towns", "build", "Town10", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "Town10.net.xml").exists() and (tmp_path / "Town10.poly.xml").exists()


def test_scenario_check_good_and_bad(library, tmp_path, capsys):
    assert cli(["scenario", "check", str(library / "cut_in.toml")]) == 0
    assert "ok:" in capsys.readouterr().out
    bad = tmp_path / "bad.toml"
    bad.write_text('town = "Town01"\nduration_s = -1\n')
    assert cli(["scenario", "check", str(bad)]) == 1
    err = capsys.readouterr().err
    assert str(bad) in err and "'duration_s'" in err


def test_console_script_help_shows_defaults():
    out = subprocess.run([sys.executable, "-m", "langauto.cli", "demo", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "demo_town01.toml" in out.stdout


def test_demo_prints_its_summary(capsys):
    assert cli(["demo"]) == 0
    out = capsys.readouterr().out
    for row in ("distance driven", "collisions", "lights passed", "route progress"):
        assert row in out


@pytest.mark.render
def test_render_writes_a_contact_sheet(tmp_path, capsys):
    from PIL import Image

    out = tmp_path / "sheet.png"
    assert cli(["render", "--town", "Town02", "--weather", "HardRainNight", "--step", "5", "--out", str(out)]) == 0
    img = Image.open(out)
    assert img.size[0] >= 640 and img.size[1] >= 400
    assert "wrote" in capsys.readouterr().out


@pytest.mark.render
def test_render_town_must_match_scenario(library, tmp_path, capsys):
    assert cli(["render", "--town", "Town05", "--scenario", str(library / "leader_brake.toml"),
                "--out", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert "--town Town05" in err and err.count("error:") == 1


@pytest.mark.slow
@pytest.mark.render
def test_demo_record_writes_a_verified_rrd(tmp_path, library):
    import shutil
    import subprocess

    rrd = tmp_path / "demo.rrd"
    sc = tmp_path / "short.toml"
    sc.write_text((library / "leader_brake.toml").read_text().replace("duration_s = 40.0", "duration_s = 1.0")
                  .replace("trigger_time_s = 8.0", "trigger_time_s = 0.5"))
    assert cli(["demo", "--scenario", str(sc), "--record", str(rrd)]) == 0
    exe = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")
    out = subprocess.run([exe, "rrd", "verify", str(rrd)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
