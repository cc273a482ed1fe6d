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


def test_one_repetition_gets_a_bootstrap_interval_over_routes_not_a_certain_zero():
    one = [row("a", 0, ds=40.0), row("b", 0, ds=60.0)]
    line = next(s for s in summarise(one) if s["tier"] == "all")
    # resampling two routes: means 40, 50, 60 with chances 1/4, 1/2, 1/4; the 2.5 and 97.5 percentiles are 40 and 60
    assert line["interval"] == "routes" and line["DS"] == 50.0 and abs(line["DS_ci95"] - 10.0) < 1e-9
    assert summarise(one) == summarise(list(reversed(one)))  # seeded and in route order: the same every time
    two = one + [row("a", 1, ds=50.0), row("b", 1, ds=70.0)]
    line = next(s for s in summarise(two) if s["tier"] == "all")
    assert line["interval"] == "reps" and line["DS"] == 55.0  # repetition means 50 and 60
    assert next(s for s in summarise([row("a", 0)]) if s["tier"] == "all")["interval"] == "none"
    assert "| ± over |" in markdown(summarise(one)).splitlines()[2]
