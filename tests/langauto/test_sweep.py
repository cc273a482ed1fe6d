"""langauto sweep: a sweep file's cells checked before anything runs, each run as an ordinary results
folder (resumed, skipped when done, on the local pool or Ray with the same rows), and its report."""

import json
import re
import shutil
from pathlib import Path

import pytest

from langauto.cli import main as cli
from langauto.errors import InputError
from langauto.runner import TIMING_FIELDS, read_results
from langauto.sweep import parse_sweep

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "sweeps" / "smoke.toml"
BASE = 'name = "s"\nreps = 1\n[[cells]]\nname = "e"\nagent = "expert"\n'


def strip(rows):
    return [{k: v for k, v in r.items() if k not in TIMING_FIELDS} for r in rows]


def test_a_sweep_file_expands_its_cells_and_says_each_mistake_in_one_line():
    s = parse_sweep(SMOKE.read_text(), "smoke.toml")
    names = [c.name for c in s.cells]
    assert names == ["expert", "baseline-langauto", "baseline-no_mislead", "baseline-frequency=0.5",
                     "baseline-frequency=2.0"]
    assert all(c.reps == 1 and c.tiers == ("tiny",) and c.towns == ("Town01",) for c in s.cells)  # the defaults
    assert s.cell("baseline-no_mislead").instructions == "no_mislead" and s.cell("baseline-frequency=2.0").frequency == 2
    assert s.tables[1].cells == ("baseline-langauto", "baseline-no_mislead")
    bad = {
        "unknown key(s) rep": BASE.replace("reps = 1", "rep = 1"),
        "cells[0] (e): unknown key(s) tier": BASE + 'tier = "tiny"\n',
        "cells[1] (f).agent: required": BASE + '[[cells]]\nname = "f"\n',
        "given twice": BASE + '[[cells]]\nname = "e"\nagent = "baseline"\n',
        "unknown 'tinny'": BASE + 'tiers = ["tinny"]\n',
        "vary: unknown key 'frequencies'": BASE + "vary = { frequencies = [1, 2] }\n",
        "names no cell": BASE + '[[tables]]\ntitle = "t"\ncells = ["x*"]\n',
        "a recipe trains a bevdriver checkpoint": BASE + 'train = "tiny"\n',
        "train or checkpoint, not both": BASE.replace('"expert"', '"bevdriver"') + 'train = "tiny"\ncheckpoint = "c"\n',
        "reps: expected an integer >= 1": BASE.replace("reps = 1", "reps = 0"),
        "reuse: only with train": BASE + 'reuse = "tiny"\n',
        "is no other recipe a cell of this sweep trains": BASE.replace('"expert"', '"bevdriver"')
        + 'train = "lmdrive-tiny"\nreuse = "tiny"\n',
        "not TOML": BASE + "[[cells\n",
    }
    for why, text in bad.items():
        with pytest.raises(InputError, match=re.escape(why)) as exc:
            parse_sweep(text, "s.toml")
        assert "\n" not in str(exc.value)


def test_every_shipped_sweep_file_parses_and_names_checkpoints_that_are_committed():
    files = sorted((ROOT / "sweeps").glob("*.toml"))
    assert {f.name for f in files} >= {"smoke.toml", "paper.toml", "paper-tiny.toml"}
    for f in files:
        s = parse_sweep(f.read_text(), f.name)
        assert s.name == f.stem and s.cells
        for c in s.cells:
            assert not c.checkpoint or (ROOT / c.checkpoint / "weights.pt").is_file(), (f.name, c.name)


def test_a_cell_that_langauto_run_would_refuse_stops_the_sweep_before_anything_runs(tmp_path, capsys):
    for line, why in (("frequency = 9.0", "instruction-frequency"), ('agent = "no_such.module:Agent"', "no_such"),
                      ("route_seed = 7\nreps = 1\ntowns = ['Town99']", "Town99")):
        f = tmp_path / "bad.toml"
        f.write_text(BASE.replace('agent = "expert"\n', "") + ('agent = "expert"\n' if "agent" not in line else "")
                     + line + "\n")
        assert cli(["sweep", str(f), "--out", str(tmp_path / "out")]) in (1, 2)
        err = capsys.readouterr().err
        assert "cell e" in err and why in err and err.count("\n") == 1
        assert not (tmp_path / "out" / "cells" / "e" / "results.jsonl").exists()


def test_the_leaderboard_layout_of_a_cell_is_its_rows():
    from langauto.leaderboard import results_json

    rows = [{"route_id": "r0", "rep": 0, "ds": 60.0, "rc": 100.0, "is": 0.6, "status": "Completed",
             "infractions": {"collision_vehicle": 1}, "distance_m": 500.0, "route_length_m": 500.0, "access": "sensors"},
            {"route_id": "r1", "rep": 0, "ds": 20.0, "rc": 40.0, "is": 0.5, "status": "Failed - timeout",
             "infractions": {"red_light": 2}, "distance_m": 500.0, "route_length_m": 900.0, "access": "sensors"}]
    lb = results_json(rows)
    recs = lb["_checkpoint"]["records"]
    assert [r["route_id"] for r in recs] == ["r0_rep0", "r1_rep0"] and lb["_checkpoint"]["progress"] == [2, 2]
    assert recs[0]["infractions"]["collisions_vehicle"] == ["Agent collided against object with type=vehicle"]
    assert len(recs[1]["infractions"]["red_light"]) == 2 and recs[1]["infractions"]["route_timeout"]
    g = lb["_checkpoint"]["global_record"]
    assert g["scores"]["score_composed"] == 40.0
    # the leaderboard's rate: per route, its count over the km its completion covers, averaged over the routes
    assert g["infractions"]["red_light"] == pytest.approx((0 + 2 / (0.40 * 0.9)) / 2)
    assert g["status"] == "Failed" and lb["values"][0] == "40.000" and lb["eligible"]
    assert len(lb["labels"]) == len(lb["values"])


@pytest.mark.sumo
@pytest.mark.slow
def test_the_smoke_sweep_runs_resumes_and_reports(tmp_path, capsys):
    out = tmp_path / "smoke"
    assert cli(["sweep", str(SMOKE), "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert "[5/5] baseline-frequency=2.0: done" in said and "smoke: 5 of 5 cells done" in said
    state = json.loads((out / "sweep.json").read_text())["cells"]
    assert {v["status"] for v in state.values()} == {"done"}
    # a cell is an ordinary results folder: the rows `langauto run` writes with the same arguments
    direct = tmp_path / "direct"
    assert cli(["run", "--agent", "baseline", "--tier", "tiny", "--towns", "Town01", "--reps", "1",
                "--instructions", "no_mislead", "--quiet", "--out", str(direct)]) == 0
    assert strip(read_results(out / "cells" / "baseline-no_mislead" / "results.jsonl")) == strip(
        read_results(direct / "results.jsonl"))
    capsys.readouterr()
    assert cli(["sweep", str(SMOKE), "--out", str(out)]) == 0  # done cells are skipped
    assert capsys.readouterr().out.count("done (skipped") == 5
    assert cli(["report", str(out)]) == 0
    text = capsys.readouterr().out
    assert "## Default vs no-mislead instructions" in text and "## DS vs instruction frequency" in text
    curve = [line.split(" | ")[1] for line in text.splitlines() if line.startswith("| baseline (langauto) |")]
    assert curve == ["x0.5", "x1", "x2"]  # the cell at the default frequency is the curve's x1
    for name in ("report.md", "cells.csv", "ds_per_tier.png", "infractions_per_km.png", "ds_vs_frequency.png"):
        assert (out / "report" / name).exists()
    rows = read_results(out / "cells" / "expert" / "results.jsonl")
    lb = json.loads((out / "cells" / "expert" / "leaderboard.json").read_text())
    assert len(lb["_checkpoint"]["records"]) == len(rows)
    assert lb["_checkpoint"]["global_record"]["scores"]["score_composed"] == pytest.approx(
        sum(r["ds"] for r in rows) / len(rows))
    # a failing cell is that cell's failure: the others are done, the sweep says which failed
    f = tmp_path / "one_bad.toml"
    f.write_text(BASE.replace('name = "s"', 'name = "bad"') + "towns = ['Town01']\n[[cells]]\nname = \"x\"\n"
                 "agent = \"tests.langauto.agents_for_tests:BadProvenanceAgent\"\ntowns = ['Town01']\n")
    assert cli(["sweep", str(f), "--out", str(tmp_path / "bad")]) == 1
    said = capsys.readouterr().out
    assert "[1/2] e: done" in said and "[2/2] x: failed" in said and "failed: x" in said
    assert "malformed hello" in said  # the run's own error, from the cell's run.log
    # another sweep's folder is refused
    assert cli(["sweep", str(f), "--out", str(out)]) == 1
    assert "holds the sweep 'smoke'" in capsys.readouterr().err


@pytest.mark.sumo
@pytest.mark.slow
def test_a_sweep_on_ray_gives_the_local_rows(tmp_path):
    pytest.importorskip("ray")
    f = tmp_path / "two.toml"
    f.write_text('name = "two"\nreps = 1\ntowns = ["Town02"]\n[[cells]]\nname = "e"\nagent = "expert"\n'
                 '[[cells]]\nname = "b"\nagent = "baseline"\n')
    assert cli(["sweep", str(f), "--out", str(tmp_path / "local")]) == 0
    assert cli(["sweep", str(f), "--out", str(tmp_path / "ray"), "--backend", "ray"]) == 0
    for name in ("e", "b"):
        assert strip(read_results(tmp_path / "ray" / "cells" / name / "results.jsonl")) == strip(
            read_results(tmp_path / "local" / "cells" / name / "results.jsonl"))
    shutil.rmtree(tmp_path / "ray")


def test_trained_cells_train_once_stay_done_and_fail_together_when_their_recipe_fails(tmp_path, monkeypatch):
    """The sweep's bookkeeping around `train` (the recipe's own run is bevdriver's, tested in test_recipe):
    each recipe trains once per sweep run, a done cell stays done on the next run, a recipe that fails fails
    the cells that need it without training again, and `reuse` must follow the cell that trains its recipe."""
    import langauto.sweep as S

    text = ('name = "t"\nreps = 1\n[[cells]]\nname = "a"\nagent = "bevdriver"\ntrain = "tiny"\n'
            '[[cells]]\nname = "b"\nagent = "bevdriver"\ntrain = "lmdrive-tiny"\nreuse = "tiny"\n'
            '[[cells]]\nname = "c"\nagent = "bevdriver"\ntrain = "tiny"\ninstructions = "no_mislead"\n')
    sweep = parse_sweep(text, "t.toml")
    trained = []

    def fake_train(recipe, folder, log, reuse=None):
        trained.append((recipe, reuse.name if reuse else None))
        return str(folder / "checkpoint")

    def run_cell(argv):  # writes what a run writes: one row into its folder
        out = Path(argv[argv.index("--out") + 1])
        out.mkdir(parents=True, exist_ok=True)
        row = {"route_id": "r", "rep": 0, "ds": 50.0, "rc": 100.0, "is": 0.5}
        (out / "results.jsonl").write_text(json.dumps(row) + "\n")
        return 0

    monkeypatch.setattr(S, "_train", fake_train)
    assert S.run_sweep(sweep, tmp_path / "s", run_cell, lambda argv: None, log=lambda s: None) == dict.fromkeys("abc", "done")
    assert trained == [("tiny", None), ("lmdrive-tiny", "tiny")]
    assert S.run_sweep(sweep, tmp_path / "s", run_cell, lambda argv: None, log=lambda s: None) == dict.fromkeys("abc", "done")
    assert json.loads((tmp_path / "s" / "sweep.json").read_text())["cells"]["a"]["status"] == "done"

    def failing_train(recipe, folder, log, reuse=None):
        trained.append(recipe)
        raise RuntimeError("bevdriver recipe tiny failed: out of disk")

    trained.clear()
    monkeypatch.setattr(S, "_train", failing_train)
    said = []
    assert S.run_sweep(sweep, tmp_path / "f", run_cell, lambda argv: None, log=said.append) == dict.fromkeys("abc", "failed")
    assert trained == ["tiny"]  # tried once; b (which links from it) and c (which needs it) fail at once
    assert "failed: a, b, c" in said[-1]
    with pytest.raises(InputError, match="must come before it"):
        parse_sweep(text.replace('name = "a"', 'name = "z"').replace(
            '[[cells]]\nname = "z"\nagent = "bevdriver"\ntrain = "tiny"\n', "") + '[[cells]]\nname = "a"\n'
                    'agent = "bevdriver"\ntrain = "tiny"\n', "t.toml")


def test_a_winner_only_where_its_interval_clears_the_others():
    from langauto.sweep_report import _verdict

    def line(ds, half, where="reps"):
        return {"DS": ds, "DS_ci95": half, "interval": where}

    assert _verdict("tiny", [("a", line(80.0, 5.0)), ("b", line(60.0, 5.0))])[0] == "a"
    assert _verdict("tiny", [("a", line(80.0, 15.0)), ("b", line(60.0, 6.0))])[0] == ""  # 65 <= 66: they overlap
    winner, said = _verdict("tiny", [("a", line(50.0, 0.0, "none")), ("b", line(49.0, 0.0, "none"))])
    assert winner == "" and "no interval" in said  # one route once: no evidence either way
