"""Summaries of result rows: what a line says about how its rows were run."""

from langauto.report import markdown, summarise


def row(route, rep, **kw):
    return {"route_id": route, "rep": rep, "tier": "tiny", "town": "Town01", "access": "sensors", "ds": 50.0,
            "rc": 100.0, "is": 0.5, "distance_m": 100.0, "infractions": {}, "status": "Completed", **kw}


def test_a_line_says_whether_events_were_on_and_how_often_each_fired():
    on = [row("a", 0, scenarios="on", fired={"cut_in": 1}), row("b", 0, scenarios="on",
                                                                 fired={"cut_in": 1, "sudden_crossing": 2})]
    line = next(s for s in summarise(on) if s["tier"] == "all")
    assert line["scenarios"] == "on" and line["fired_cut_in"] == 2 and line["fired_sudden_crossing"] == 2
    old = [row("a", 0)]  # a row from before the events: they were off
    assert summarise(old)[0]["scenarios"] == "off" and not any(k.startswith("fired_") for k in summarise(old)[0])
    mixed = next(s for s in summarise(on + [row("c", 0, scenarios="off")]) if s["tier"] == "all")
    assert mixed["scenarios"] == "off/on"
    table = markdown(summarise(on))
    assert table.splitlines()[2].endswith("| events |") and all(x.endswith("| on |") for x in table.splitlines()[4:6])
