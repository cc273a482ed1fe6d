"""A run's rows in the CARLA leaderboard 1.0 results layout (the ``_checkpoint`` / ``records`` /
``scores`` / ``infractions`` JSON that leaderboard tools read): a pure function of the rows.

Each (route, repetition) is a record, indexed in the run's order; the global record averages the
scores over the records and each infraction class's rate per km, as the leaderboard 1.0's
``compute_global_statistics`` does: per record, its count over the kilometres its completion covers
(RC x route length, at least 1 m), averaged over the records. Our counts become that many entries of
the class's message list.
"""

from __future__ import annotations

import json
from pathlib import Path

# our infraction names -> the leaderboard's keys and messages
CLASSES = {"collision_pedestrian": ("collisions_pedestrian", "Agent collided against object with type=walker"),
           "collision_vehicle": ("collisions_vehicle", "Agent collided against object with type=vehicle"),
           "collision_layout": ("collisions_layout", "Agent collided against object with type=static"),
           "red_light": ("red_light", "Agent ran a red light"),
           "stop_sign": ("stop_infraction", "Agent ran a stop sign")}
ENDS = {"route_deviation": ("route_dev", "Agent deviated from the route"),
        "timeout": ("route_timeout", "Route timeout"),
        "agent_blocked": ("vehicle_blocked", "Agent got blocked")}
KEYS = ("collisions_layout", "collisions_pedestrian", "collisions_vehicle", "outside_route_lanes", "red_light",
        "route_dev", "route_timeout", "stop_infraction", "vehicle_blocked")
LABELS = ("Avg. driving score", "Avg. route completion", "Avg. infraction penalty", "Collisions with pedestrians",
          "Collisions with vehicles", "Collisions with layout", "Red lights infractions", "Stop sign infractions",
          "Off-road infractions", "Route deviations", "Route timeouts", "Agent blocked")


def _end(status: str) -> str:
    """The leaderboard's end infraction of a row's status (langauto.metrics.STATUS), '' for none."""
    return {"Failed - timeout": "timeout", "Failed - route deviation": "route_deviation",
            "Failed - agent blocked": "agent_blocked"}.get(status, "")


def record(index: int, row: dict) -> dict:
    """One route's record as the leaderboard writes it."""
    inf = {k: [] for k in KEYS}
    for ours, (key, msg) in CLASSES.items():
        inf[key] += [msg] * int(row.get("infractions", {}).get(ours, 0))
    if row.get("off_route_pct", 0.0) > 0:
        inf["outside_route_lanes"].append(f"Agent went outside its route lanes for about "
                                          f"{row['off_route_pct']:.2f}% of the completed route")
    end = _end(row.get("status", ""))
    if end:
        inf[ENDS[end][0]].append(ENDS[end][1])
    return {"index": index, "route_id": f"{row['route_id']}_rep{row['rep']}", "status": row["status"],
            "infractions": inf,
            "scores": {"score_composed": row["ds"], "score_route": row["rc"], "score_penalty": row["is"]},
            "meta": {"route_length": row.get("route_length_m", 0.0), "duration_game": row.get("duration_s", 0.0),
                     "duration_system": row.get("wall_s", 0.0)}}


def results_json(rows: list[dict], total: int | None = None, finished: bool = True) -> dict:
    """The leaderboard's results file for ``rows`` (``total``: the records the run was to have, default all;
    ``finished``: whether the run has ended: "Finished" or "Started")."""
    rows = sorted(rows, key=lambda r: (r["rep"], r["route_id"]))
    records = [record(k, r) for k, r in enumerate(rows)]
    n = max(len(records), 1)
    kms = [max(rec["scores"]["score_route"] / 100.0 * rec["meta"]["route_length"] / 1000.0, 0.001) for rec in records]
    per_km = {k: sum(len(rec["infractions"][k]) / km for rec, km in zip(records, kms)) / n for k in KEYS}
    scores = {s: sum(rec["scores"][s] for rec in records) / n for s in ("score_composed", "score_route", "score_penalty")}
    glob = {"index": -1, "route_id": -1, "status": "Completed" if all(r["status"] == "Completed" for r in rows)
            else "Failed", "infractions": per_km, "scores": scores,
            "meta": {"exceptions": [[rec["route_id"], rec["index"], rec["status"]] for rec in records
                                    if rec["status"] != "Completed"]}}
    values = [f"{scores['score_composed']:.3f}", f"{scores['score_route']:.3f}", f"{scores['score_penalty']:.3f}"] + [
        f"{per_km[k]:.3f}" for k in ("collisions_pedestrian", "collisions_vehicle", "collisions_layout", "red_light",
                                     "stop_infraction", "outside_route_lanes", "route_dev", "route_timeout",
                                     "vehicle_blocked")]
    done = len(records)
    return {"_checkpoint": {"global_record": glob, "progress": [done, total if total is not None else done],
                            "records": records},
            "entry_status": "Finished" if finished and (total is None or done >= total) else "Started",
            "eligible": all(r.get("access", "sensors") == "sensors" for r in rows),
            "sensors": [], "values": values, "labels": list(LABELS)}


def write_results_json(rows: list[dict], path: Path, finished: bool = True) -> Path:
    path = Path(path)
    path.write_text(json.dumps(results_json(rows, finished=finished), indent=2))
    return path
