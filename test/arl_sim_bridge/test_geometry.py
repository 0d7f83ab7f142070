"""Tests for arl_sim_bridge.geometry against plain-Python brute-force references."""

from __future__ import annotations

import math

import numpy as np
import pytest

from arl_sim_bridge.geometry import box_corners, boxes_overlap, ray_box_ranges

# ---------------------------------------------------------------------------
# Plain-Python references. They deliberately share no code with the module
# under test (not even box_corners), so a shared bug cannot hide itself.
# ---------------------------------------------------------------------------


def _ref_corners(cx, cy, heading, length, width):
    """Counter-clockwise corners, starting at front-right."""
    c, s = math.cos(heading), math.sin(heading)
    hl, hw = 0.5 * length, 0.5 * width
    out = []
    for lx, ly in ((hl, -hw), (hl, hw), (-hl, hw), (-hl, -hw)):
        out.append((cx + lx * c - ly * s, cy + lx * s + ly * c))
    return out


def _cross(ax, ay, bx, by):
    return ax * by - ay * bx


def _point_in_convex(px, py, poly):
    """Inclusive point-in-polygon test for a counter-clockwise convex polygon."""
    for i in range(len(poly)):
        (ax, ay), (bx, by) = poly[i], poly[(i + 1) % len(poly)]
        if _cross(bx - ax, by - ay, px - ax, py - ay) < 0.0:
            return False
    return True


def _segment_hit_param(p, r, q, s):
    """Parameter t in [0, 1] where segment p + t*r meets segment q + u*s, or None."""
    denom = _cross(r[0], r[1], s[0], s[1])
    if denom == 0.0:
        # Parallel or collinear: a measure-zero event for random inputs.
        return None
    qp = (q[0] - p[0], q[1] - p[1])
    t = _cross(qp[0], qp[1], s[0], s[1]) / denom
    u = _cross(qp[0], qp[1], r[0], r[1]) / denom
    if 0.0 <= t <= 1.0 and 0.0 <= u <= 1.0:
        return t
    return None


def _ref_ranges(origin, angles, max_range, centers, headings, lengths, widths):
    """Each ray as a segment of length max_range against each of the 4 box edges."""
    ox, oy = float(origin[0]), float(origin[1])
    polys = [
        _ref_corners(c[0], c[1], h, length, width)
        for c, h, length, width in zip(centers, headings, lengths, widths, strict=False)
    ]
    if any(_point_in_convex(ox, oy, poly) for poly in polys):
        return [0.0] * len(angles)
    out = []
    for angle in angles:
        r = (max_range * math.cos(angle), max_range * math.sin(angle))
        best = max_range
        for poly in polys:
            for i in range(4):
                a, b = poly[i], poly[(i + 1) % 4]
                t = _segment_hit_param((ox, oy), r, a, (b[0] - a[0], b[1] - a[1]))
                if t is not None:
                    best = min(best, t * max_range)
        out.append(best)
    return out


def _orient(a, b, c):
    return _cross(b[0] - a[0], b[1] - a[1], c[0] - a[0], c[1] - a[1])


def _segments_intersect(a, b, c, d):
    """Inclusive segment-segment intersection test (proper and touching)."""
    d1, d2 = _orient(c, d, a), _orient(c, d, b)
    d3, d4 = _orient(a, b, c), _orient(a, b, d)
    if ((d1 > 0 > d2) or (d1 < 0 < d2)) and ((d3 > 0 > d4) or (d3 < 0 < d4)):
        return True

    def on_segment(p, q, x):
        in_x = min(p[0], q[0]) <= x[0] <= max(p[0], q[0])
        return in_x and min(p[1], q[1]) <= x[1] <= max(p[1], q[1])

    return (
        (d1 == 0 and on_segment(c, d, a))
        or (d2 == 0 and on_segment(c, d, b))
        or (d3 == 0 and on_segment(a, b, c))
        or (d4 == 0 and on_segment(a, b, d))
    )


def _ref_overlap(poly_a, poly_b):
    """Convex polygons overlap iff two edges cross or one contains a corner of the other."""
    for i in range(4):
        for j in range(4):
            if _segments_intersect(poly_a[i], poly_a[(i + 1) % 4], poly_b[j], poly_b[(j + 1) % 4]):
                return True
    return _point_in_convex(*poly_b[0], poly_a) or _point_in_convex(*poly_a[0], poly_b)


def _random_boxes(rng, n, spread, center=(0.0, 0.0)):
    return {
        "centers": np.asarray(center) + rng.uniform(-spread, spread, size=(n, 2)),
        "headings": rng.uniform(-math.pi, math.pi, size=n),
        "lengths": rng.uniform(0.5, 6.0, size=n),
        "widths": rng.uniform(0.3, 3.0, size=n),
    }


def _no_boxes():
    return {"centers": np.zeros((0, 2)), "headings": [], "lengths": [], "widths": []}


def _box(cx, cy, heading, length, width):
    return {"centers": [[cx, cy]], "headings": [heading], "lengths": [length], "widths": [width]}


# ---------------------------------------------------------------------------
# box_corners
# ---------------------------------------------------------------------------


def test_box_corners_axis_aligned_order():
    corners = box_corners([[1.0, 2.0]], headings=[0.0], lengths=[4.0], widths=[2.0])
    expected = [[[3.0, 1.0], [3.0, 3.0], [-1.0, 3.0], [-1.0, 1.0]]]
    np.testing.assert_allclose(corners, expected, atol=1e-12)


def test_box_corners_rotated_quarter_turn():
    corners = box_corners([[0.0, 0.0]], headings=[math.pi / 2], lengths=[4.0], widths=[2.0])
    # Front now points to +y, so front-right is at (+1, +2).
    expected = [[[1.0, 2.0], [-1.0, 2.0], [-1.0, -2.0], [1.0, -2.0]]]
    np.testing.assert_allclose(corners, expected, atol=1e-12)


def test_box_corners_random_match_reference_and_are_ccw():
    rng = np.random.default_rng(0)
    boxes = _random_boxes(rng, 50, 10.0)
    corners = box_corners(**boxes)
    assert corners.shape == (50, 4, 2)
    for k in range(50):
        ref = _ref_corners(
            boxes["centers"][k, 0],
            boxes["centers"][k, 1],
            boxes["headings"][k],
            boxes["lengths"][k],
            boxes["widths"][k],
        )
        np.testing.assert_allclose(corners[k], ref, atol=1e-12)
    x, y = corners[..., 0], corners[..., 1]
    signed_area = 0.5 * np.sum(x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y, axis=1)
    np.testing.assert_allclose(signed_area, boxes["lengths"] * boxes["widths"], rtol=1e-12)


def test_box_corners_empty():
    assert box_corners(**_no_boxes()).shape == (0, 4, 2)


# ---------------------------------------------------------------------------
# ray_box_ranges
# ---------------------------------------------------------------------------


def test_ray_box_ranges_matches_brute_force():
    rng = np.random.default_rng(1234)
    n_inside = n_hit = n_miss = 0
    for _ in range(300):
        origin = rng.uniform(-10.0, 10.0, size=2)
        n_boxes = int(rng.integers(0, 9))
        # Boxes around the origin so that hits, misses and inside cases all occur.
        boxes = _random_boxes(rng, n_boxes, 12.0, center=origin)
        angles = rng.uniform(-math.pi, math.pi, size=int(rng.integers(1, 17)))
        max_range = float(rng.uniform(1.0, 25.0))
        got = ray_box_ranges(origin, angles=angles, max_range=max_range, **boxes)
        ref = _ref_ranges(origin, angles, max_range, **boxes)
        assert got.shape == angles.shape
        np.testing.assert_allclose(got, ref, rtol=0.0, atol=1e-9)
        n_inside += int(np.all(got == 0.0))
        n_hit += int(np.sum((got > 0.0) & (got < max_range)))
        n_miss += int(np.sum(got == max_range))
    # Guard against a vacuous comparison (e.g. every ray missing).
    assert n_inside >= 5
    assert n_hit >= 100
    assert n_miss >= 100


def test_ray_box_ranges_many_rays_many_boxes_match_brute_force():
    rng = np.random.default_rng(7)
    for _ in range(5):
        origin = rng.uniform(-5.0, 5.0, size=2)
        boxes = _random_boxes(rng, 30, 30.0, center=origin)
        angles = np.linspace(-math.pi, math.pi, 40, endpoint=False)
        got = ray_box_ranges(origin, angles=angles, max_range=50.0, **boxes)
        ref = _ref_ranges(origin, angles, 50.0, **boxes)
        np.testing.assert_allclose(got, ref, rtol=0.0, atol=1e-9)


def test_origin_inside_box_gives_zero():
    angles = np.linspace(-math.pi, math.pi, 16, endpoint=False)
    ranges = ray_box_ranges(
        [0.3, -0.2], angles=angles, max_range=30.0, **_box(0.0, 0.0, 0.7, 4.0, 2.0)
    )
    np.testing.assert_array_equal(ranges, np.zeros(16))


def test_origin_on_boundary_gives_zero_entering_and_leaving():
    ranges = ray_box_ranges(
        [4.0, 0.0], angles=[0.0, math.pi], max_range=30.0, **_box(5.0, 0.0, 0.0, 2.0, 2.0)
    )
    np.testing.assert_array_equal(ranges, [0.0, 0.0])


def test_no_boxes_gives_max_range():
    ranges = ray_box_ranges([1.0, 2.0], angles=[0.0, 1.0, -2.0], max_range=12.5, **_no_boxes())
    np.testing.assert_array_equal(ranges, [12.5, 12.5, 12.5])


def test_no_rays_gives_empty():
    ranges = ray_box_ranges(
        [0.0, 0.0], angles=np.zeros(0), max_range=5.0, **_box(5.0, 0.0, 0.0, 2.0, 2.0)
    )
    assert ranges.shape == (0,)


def test_box_beyond_max_range_gives_max_range():
    ranges = ray_box_ranges(
        [0.0, 0.0], angles=[0.0], max_range=10.0, **_box(20.0, 0.0, 0.3, 4.0, 2.0)
    )
    np.testing.assert_array_equal(ranges, [10.0])


def test_box_behind_ray_gives_max_range():
    ranges = ray_box_ranges(
        [0.0, 0.0], angles=[math.pi], max_range=30.0, **_box(5.0, 0.0, 0.0, 2.0, 2.0)
    )
    np.testing.assert_array_equal(ranges, [30.0])


@pytest.mark.filterwarnings("error")
def test_axis_aligned_rays_parallel_slabs():
    # Heading 0 and ray angle 0 make the ray's local y component exactly 0,
    # so the y slab divides by zero; that must neither warn nor corrupt the range.
    box = _box(5.0, 0.0, 0.0, 2.0, 2.0)
    ranges = ray_box_ranges(
        [0.0, 0.0], angles=[0.0, math.pi / 2, math.pi, -math.pi / 2], max_range=30.0, **box
    )
    np.testing.assert_allclose(ranges, [4.0, 30.0, 30.0, 30.0], atol=1e-12)
    # Parallel ray inside the y slab, off-center: still hits the near face.
    ranges = ray_box_ranges([0.0, 0.5], angles=[0.0], max_range=30.0, **box)
    np.testing.assert_allclose(ranges, [4.0], atol=1e-12)
    # Parallel ray outside the y slab: misses.
    ranges = ray_box_ranges([0.0, 2.0], angles=[0.0], max_range=30.0, **box)
    np.testing.assert_array_equal(ranges, [30.0])
    # Straight down onto the top face (cos(-pi/2) is only approximately 0).
    ranges = ray_box_ranges([5.0, 5.0], angles=[-math.pi / 2], max_range=30.0, **box)
    np.testing.assert_allclose(ranges, [4.0], atol=1e-12)


def test_rotated_box_hit_on_vertex():
    # A 2x2 square turned 45 degrees points a vertex at the origin.
    ranges = ray_box_ranges(
        [0.0, 0.0], angles=[0.0], max_range=30.0, **_box(5.0, 0.0, math.pi / 4, 2.0, 2.0)
    )
    np.testing.assert_allclose(ranges, [5.0 - math.sqrt(2.0)], atol=1e-12)


def test_nearest_of_several_boxes_wins():
    boxes = {
        "centers": [[10.0, 0.0], [5.0, 0.0], [0.0, 7.0]],
        "headings": [0.0, 0.0, 0.0],
        "lengths": [2.0, 2.0, 2.0],
        "widths": [2.0, 2.0, 2.0],
    }
    ranges = ray_box_ranges([0.0, 0.0], angles=[0.0, math.pi / 2], max_range=30.0, **boxes)
    np.testing.assert_allclose(ranges, [4.0, 6.0], atol=1e-12)


@pytest.mark.parametrize("max_range", [0.0, -1.0, math.inf, math.nan])
def test_invalid_max_range_raises(max_range):
    with pytest.raises(ValueError, match="max_range"):
        ray_box_ranges([0.0, 0.0], angles=[0.0], max_range=max_range, **_no_boxes())


# ---------------------------------------------------------------------------
# boxes_overlap
# ---------------------------------------------------------------------------


def _overlap(single, others):
    (cx, cy), heading, length, width = single
    return boxes_overlap([cx, cy], heading=heading, length=length, width=width, **others)


def test_boxes_overlap_matches_brute_force():
    rng = np.random.default_rng(99)
    n_true = n_false = 0
    for _ in range(200):
        center = rng.uniform(-3.0, 3.0, size=2)
        heading = float(rng.uniform(-math.pi, math.pi))
        length = float(rng.uniform(0.5, 6.0))
        width = float(rng.uniform(0.3, 3.0))
        boxes = _random_boxes(rng, int(rng.integers(0, 10)), 6.0)
        got = boxes_overlap(center, heading=heading, length=length, width=width, **boxes)
        poly = _ref_corners(center[0], center[1], heading, length, width)
        ref = [
            _ref_overlap(poly, _ref_corners(c[0], c[1], h, bl, bw))
            for c, h, bl, bw in zip(
                boxes["centers"], boxes["headings"], boxes["lengths"], boxes["widths"], strict=False
            )
        ]
        assert got.dtype == bool
        np.testing.assert_array_equal(got, np.asarray(ref, dtype=bool).reshape(-1))
        n_true += int(got.sum())
        n_false += int((~got).sum())
    assert n_true >= 100
    assert n_false >= 100


def test_identical_boxes_overlap():
    assert _overlap(((1.0, 2.0), 0.4, 4.0, 2.0), _box(1.0, 2.0, 0.4, 4.0, 2.0)).tolist() == [True]


def test_far_boxes_do_not_overlap():
    assert _overlap(((0.0, 0.0), 0.4, 4.0, 2.0), _box(50.0, -3.0, 1.0, 4.0, 2.0)).tolist() == [
        False
    ]


def test_touching_edges_and_corners_count_as_overlap():
    single = ((0.0, 0.0), 0.0, 2.0, 1.0)
    others = {
        "centers": [[2.0, 0.0], [2.0, 1.0], [2.0 + 1e-9, 0.0]],
        "headings": [0.0, 0.0, 0.0],
        "lengths": [2.0, 2.0, 2.0],
        "widths": [1.0, 1.0, 1.0],
    }
    # Shared edge, shared corner, and a hair apart.
    assert _overlap(single, others).tolist() == [True, True, False]


def test_rotated_45_close_along_diagonal_do_not_overlap():
    # Two unit squares, both turned 45 degrees, 1.1 apart along their common
    # long axis: separated by 0.1, yet their bounding circles overlap.
    h = math.pi / 4
    offset = 1.1 / math.sqrt(2.0)
    single = ((0.0, 0.0), h, 1.0, 1.0)
    other = _box(offset, offset, h, 1.0, 1.0)
    distance = math.hypot(offset, offset)
    assert distance < 2 * (math.sqrt(2.0) / 2)
    assert _overlap(single, other).tolist() == [False]
    assert not _ref_overlap(
        _ref_corners(0.0, 0.0, h, 1.0, 1.0), _ref_corners(offset, offset, h, 1.0, 1.0)
    )


@pytest.mark.parametrize("swap", [False, True])
@pytest.mark.parametrize(("d", "expected"), [(0.9, False), (0.8, True)])
def test_square_and_diamond_on_diagonal(d, expected, swap):
    # Axis-aligned unit square and a unit square turned 45 degrees centered at
    # (d, d). The diamond's near edge x + y = 2d - sqrt(2)/2 clears the
    # square's corner (x + y = 1) iff d > 0.854. The separating axis is the
    # diamond's, so swapping the roles exercises both pairs of candidate axes.
    square = ((0.0, 0.0), 0.0, 1.0, 1.0)
    diamond = ((d, d), math.pi / 4, 1.0, 1.0)
    assert math.hypot(d, d) < 2 * (math.sqrt(2.0) / 2)  # bounding circles overlap
    single, ((ox, oy), oh, ol, ow) = (diamond, square) if swap else (square, diamond)
    assert _overlap(single, _box(ox, oy, oh, ol, ow)).tolist() == [expected]


def test_boxes_overlap_empty():
    got = boxes_overlap([0.0, 0.0], heading=0.0, length=1.0, width=1.0, **_no_boxes())
    assert got.shape == (0,)
    assert got.dtype == bool


# ---------------------------------------------------------------------------
# Shape validation
# ---------------------------------------------------------------------------


def test_bad_centers_shape_names_it():
    with pytest.raises(ValueError, match=r"centers has shape \(3, 3\), expected \(N, 2\)"):
        box_corners(np.zeros((3, 3)), headings=np.zeros(3), lengths=np.ones(3), widths=np.ones(3))


@pytest.mark.parametrize("name", ["headings", "lengths", "widths"])
def test_mismatched_box_arrays_name_the_offender(name):
    boxes = {
        "centers": np.zeros((4, 2)),
        "headings": np.zeros(4),
        "lengths": np.ones(4),
        "widths": np.ones(4),
    }
    boxes[name] = np.ones(3)
    with pytest.raises(ValueError, match=rf"{name} has shape \(3,\), expected \(N,\) = \(4,\)"):
        ray_box_ranges([0.0, 0.0], angles=[0.0], max_range=1.0, **boxes)
    with pytest.raises(ValueError, match=rf"{name} has shape \(3,\)"):
        boxes_overlap([0.0, 0.0], heading=0.0, length=1.0, width=1.0, **boxes)
    with pytest.raises(ValueError, match=rf"{name} has shape \(3,\)"):
        box_corners(**boxes)


def test_bad_origin_and_angles_shapes():
    with pytest.raises(ValueError, match=r"origin has shape \(3,\), expected \(2,\)"):
        ray_box_ranges([0.0, 0.0, 0.0], angles=[0.0], max_range=1.0, **_no_boxes())
    with pytest.raises(ValueError, match=r"angles has shape \(2, 2\), expected \(n_rays,\)"):
        ray_box_ranges([0.0, 0.0], angles=np.zeros((2, 2)), max_range=1.0, **_no_boxes())


def test_bad_single_box_shapes():
    with pytest.raises(ValueError, match=r"center has shape \(1, 2\), expected \(2,\)"):
        boxes_overlap([[0.0, 0.0]], heading=0.0, length=1.0, width=1.0, **_no_boxes())
    with pytest.raises(ValueError, match=r"heading has shape \(2,\), expected \(\)"):
        boxes_overlap([0.0, 0.0], heading=[0.0, 1.0], length=1.0, width=1.0, **_no_boxes())
