"""The docs' score tables are what ``langauto report`` makes of the committed results, and the README stays a page."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from langauto.cli import main as cli

ROOT = Path(__file__).resolve().parent.parent
BEGIN = re.compile(r"^<!-- langauto report (.+?) -->$")
END = "<!-- end report -->"


def report_blocks(text: str) -> list[tuple[list[str], str]]:
    """(the report's arguments, the text between its markers) for every generated table in a page."""
    out, lines, k = [], text.splitlines(), 0
    while k < len(lines):
        m = BEGIN.match(lines[k].strip())
        if m:
            end = next((j for j in range(k + 1, len(lines)) if lines[j].strip() == END), None)
            assert end is not None, f"line {k + 1}: a report block without {END!r}"
            out.append((m.group(1).split(), "\n".join(lines[k + 1:end]).strip("\n") + "\n"))
            k = end
        k += 1
    return out


def pages() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


def test_the_block_reader_finds_a_block_and_its_arguments():
    text = "x\n<!-- langauto report results/a --by town -->\n| a |\n|---|\n<!-- end report -->\ny\n"
    assert report_blocks(text) == [(["results/a", "--by", "town"], "| a |\n|---|\n")]


def test_every_score_table_in_the_docs_is_its_report(capsys, monkeypatch):
    monkeypatch.chdir(ROOT)  # the blocks name results/ folders from the repository's root
    blocks = [(page, args, body) for page in pages() for args, body in report_blocks(page.read_text())]
    assert any(page.name == "README.md" for page, _a, _b in blocks)  # the README's one table is generated
    for page, args, body in blocks:
        capsys.readouterr()
        assert cli(["report", *args]) == 0
        assert capsys.readouterr().out == body, f"{page.relative_to(ROOT)}: the table under 'langauto report {' '.join(args)}'"


def test_the_report_of_a_run_is_its_rows_summarised(tmp_path, capsys):
    import json

    rows = [{"route_id": f"r{k % 2}", "rep": rep, "town": "Town01", "tier": "tiny", "agent": "a", "access": "sensors",
             "ds": ds, "rc": 100.0, "is": ds / 100.0, "status": "Completed", "infractions": {}, "per_km": {},
             "misleading_shown": 0, "misleading_complied": 0, "following": {}, "distance_m": 50.0,
             "duration_s": 10.0, "off_route_pct": 0.0, "collision_classes": {}}
            for k, (rep, ds) in enumerate([(0, 40.0), (0, 60.0), (1, 70.0), (1, 90.0)])]
    (tmp_path / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert cli(["report", str(tmp_path)]) == 0
    line = capsys.readouterr().out.splitlines()[2]
    # repetition means 50 and 80: mean 65, half-width t(0.975, 1) x sd / sqrt(2) = 12.706 x 21.213 / 1.414 = 190.6
    assert line.startswith("| a | sensors | tiny | all | 2 x 2 | reps | 65.0 ± 190.6 | 100.0 ± 0.0 | 0.650 ± 1.906 |")


@pytest.mark.parametrize("page", ["README.md"])
def test_the_readme_is_a_page(page):
    assert len((ROOT / page).read_text().splitlines()) <= 150
