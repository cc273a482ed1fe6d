import math

import pytest
from shapely.geometry import Polygon, box

from sumo_scenarios.geometry import Bitmap, box_corners, boxes_overlap


def test_box_corners_rotate_with_yaw():
    c = box_corners(0.0, 0.0, math.pi / 2, 4.0, 2.0)
    assert max(c[:, 1]) == pytest.approx(2.0) and max(abs(c[:, 0])) == pytest.approx(1.0)
    assert c[0] == pytest.approx((-1.0, 2.0))  # front-left of a box facing north


def test_overlap_and_separation():
    a = box_corners(0, 0, 0, 4, 2)
    assert boxes_overlap(a, box_corners(3.9, 0, 0, 4, 2))
    assert not boxes_overlap(a, box_corners(4.1, 0, 0, 4, 2))
    assert not boxes_overlap(a, box_corners(0, 2.1, 0, 4, 2))
    # a rotated box whose bounding boxes overlap but which does not touch
    assert not boxes_overlap(a, box_corners(3.3, 2.3, math.pi / 4, 2, 0.5))
    assert boxes_overlap(a, box_corners(2.2, 1.2, math.pi / 4, 2, 0.5))


def test_bitmap_matches_the_polygons():
    area = [box(0, 0, 10, 4), Polygon([(10, 0), (20, 0), (15, 8)])]
    bm = Bitmap(area, resolution_m=0.1)
    assert bm.contains(5, 2) and bm.contains(15, 4) and bm.contains(0.2, 0.2)
    assert not bm.contains(5, 4.5) and not bm.contains(11, 6) and not bm.contains(-3, 1) and not bm.contains(500, 0)
