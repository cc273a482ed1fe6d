"""Route planning facts the agents read: where a lane of the same direction runs beside the planned one."""

import pytest

from towns import resolve_net
from towns.netfile import read_net
from towns.routing import passing_spans, plan_route


def test_passing_spans_are_the_lane_stretches_with_a_driving_lane_beside():
    net = resolve_net("Town03").net  # the avenue: three driving lanes each way, then into the roundabout
    plan = plan_route(net, ("g20_g21", "g21_ra_s"))
    spans = passing_spans(net, plan)
    lanes = {(st.start_s_m, st.end_s_m): st for st in plan.steps if st.kind == "lane"}
    assert spans and all((a, b) in lanes for a, b, _off in spans)  # never inside a junction
    sumo = read_net(net)
    for a, b, off in spans:
        st = lanes[(a, b)]
        edge = sumo.getEdge(st.edge_id).getLanes()
        own, beside = edge[st.lane_index], edge[st.lane_index + (1 if off > 0 else -1)]
        assert beside.allows("passenger")
        assert abs(off) == pytest.approx((own.getWidth() + beside.getWidth()) / 2)
    town01 = resolve_net("Town01").net  # one lane each way: nowhere to pass
    assert passing_spans(town01, plan_route(town01, ("bw_b2", "b2_m4"))) == ()
