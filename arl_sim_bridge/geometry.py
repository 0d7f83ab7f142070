"""Vectorised 2-D geometry for oriented boxes (vehicles) in the simulator bridge.

Pure numpy on purpose: this module sits on the hot path of the simulated lidar
and the collision checks, and must stay importable without ROS or highway-env.

Conventions shared by every function:

* A box is described by its center ``(x, y)``, its ``heading`` in radians
  (counter-clockwise from +x), its ``length`` along the heading and its
  ``width`` across it. Lengths and widths are assumed non-negative and finite;
  they are not checked, to keep the per-call overhead low.
* Inputs are converted to ``float64`` arrays; inconsistent shapes raise
  :class:`ValueError` naming the offending argument and the expected shape.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["box_corners", "boxes_overlap", "ray_box_ranges"]

# Local-frame corner signs, counter-clockwise starting at front-right, so that
# the corners form a positively oriented polygon (what shoelace/area code expects).
_CORNER_SIGN_X = np.array([1.0, 1.0, -1.0, -1.0])
_CORNER_SIGN_Y = np.array([-1.0, 1.0, 1.0, -1.0])


def _as_array(
    name: str, value: ArrayLike, shape: tuple[int | None, ...], expected: str
) -> np.ndarray:
    """Converts ``value`` to a float64 array and checks its shape.

    Args:
        name: Argument name, used in the error message.
        value: The value to convert.
        shape: Required shape; ``None`` entries accept any size.
        expected: Human-readable expected shape for the error message.

    Returns:
        The value as a float64 array (no copy if it already is one).

    Raises:
        ValueError: If the shape does not match.
    """
    arr = np.asarray(value, dtype=np.float64)
    got = arr.shape
    # The plain tuple comparison settles fully specified shapes without the
    # (comparatively slow) generator; this runs several times per lidar scan.
    if len(got) != len(shape) or (
        got != shape
        and any(want is not None and want != g for want, g in zip(shape, got, strict=True))
    ):
        raise ValueError(f"{name} has shape {arr.shape}, expected {expected}")
    return arr


def _as_boxes(
    centers: ArrayLike, headings: ArrayLike, lengths: ArrayLike, widths: ArrayLike
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Validates a batch of N boxes; N is taken from ``centers``."""
    centers = _as_array("centers", centers, (None, 2), "(N, 2)")
    n = centers.shape[0]
    # N comes from centers, so say so: otherwise "(N,)" alone would not explain
    # why a perfectly 1-D array was rejected.
    expected = f"(N,) = ({n},) to match centers"
    headings = _as_array("headings", headings, (n,), expected)
    lengths = _as_array("lengths", lengths, (n,), expected)
    widths = _as_array("widths", widths, (n,), expected)
    return centers, headings, lengths, widths


def box_corners(
    centers: ArrayLike, *, headings: ArrayLike, lengths: ArrayLike, widths: ArrayLike
) -> np.ndarray:
    """Returns the corners of N oriented rectangles.

    Args:
        centers: Box centers, shape (N, 2).
        headings: Box headings in radians, counter-clockwise from +x, shape (N,).
        lengths: Extent along the heading, shape (N,).
        widths: Extent across the heading, shape (N,).

    Returns:
        Array of shape (N, 4, 2). The corners of each box are in
        counter-clockwise order starting at front-right: front-right,
        front-left, rear-left, rear-right.

    Raises:
        ValueError: If the input shapes are inconsistent.
    """
    centers, headings, lengths, widths = _as_boxes(centers, headings, lengths, widths)
    cos_h = np.cos(headings)[:, None]
    sin_h = np.sin(headings)[:, None]
    local_x = (0.5 * lengths)[:, None] * _CORNER_SIGN_X
    local_y = (0.5 * widths)[:, None] * _CORNER_SIGN_Y
    corners = np.empty((centers.shape[0], 4, 2))
    corners[..., 0] = centers[:, 0:1] + local_x * cos_h - local_y * sin_h
    corners[..., 1] = centers[:, 1:2] + local_x * sin_h + local_y * cos_h
    return corners


def ray_box_ranges(
    origin: ArrayLike,
    *,
    angles: ArrayLike,
    max_range: float,
    centers: ArrayLike,
    headings: ArrayLike,
    lengths: ArrayLike,
    widths: ArrayLike,
) -> np.ndarray:
    """Casts rays from one origin and returns the distance to the nearest box.

    Every ray is intersected with every box at once using the exact slab
    method in each box's local frame, broadcast over boxes x rays, so the
    cost is a fixed number of numpy calls on (2, N, n_rays) arrays whatever
    the scene. Culling far boxes beforehand is left to the caller.

    Args:
        origin: Ray origin in world coordinates, shape (2,).
        angles: World-frame ray directions in radians, counter-clockwise
            from +x, shape (n_rays,).
        max_range: Maximum range; must be finite and > 0.
        centers: Box centers, shape (N, 2). N may be 0.
        headings: Box headings in radians, shape (N,).
        lengths: Box extents along their heading, shape (N,).
        widths: Box extents across their heading, shape (N,).

    Returns:
        Array of shape (n_rays,): for each ray, the distance from ``origin``
        to its first intersection with any box, or ``max_range`` if there is
        none within ``max_range``. The range is 0 for every ray when the
        origin lies strictly inside a box, and for every ray that enters or
        leaves a box whose boundary the origin lies on. A ray running exactly
        along a box edge (a measure-zero case) may be reported as a hit or a
        miss.

    Raises:
        ValueError: If the input shapes are inconsistent or ``max_range`` is
            not finite and > 0.
    """
    origin = _as_array("origin", origin, (2,), "(2,)")
    angles = _as_array("angles", angles, (None,), "(n_rays,)")
    centers, headings, lengths, widths = _as_boxes(centers, headings, lengths, widths)
    max_range = float(max_range)
    if not (math.isfinite(max_range) and max_range > 0.0):
        raise ValueError(f"max_range is {max_range!r}, expected a finite value > 0")
    if centers.shape[0] == 0 or angles.shape[0] == 0:
        return np.full(angles.shape[0], max_range)

    n_boxes = centers.shape[0]
    n_rays = angles.shape[0]
    # Per-call numpy overhead dominates at lidar sizes (tens of rays and
    # boxes), so the x and y slabs are processed together as a leading axis of
    # size 2 and all arrays are (2, N, n_rays): half the calls of handling
    # each slab separately. Boxes come before rays because the final
    # reduction over boxes is then along a leading axis, which numpy does
    # about twice as fast as along the last one.
    #
    # rot[0] holds each box's local x axis and rot[1] its local y axis, so
    # rot[k] @ v is the k-th local coordinate of the world vector v.
    rot = np.empty((2, n_boxes, 2))
    np.cos(headings, out=rot[0, :, 0])
    np.sin(headings, out=rot[0, :, 1])
    np.negative(rot[0, :, 1], out=rot[1, :, 0])
    rot[1, :, 1] = rot[0, :, 0]
    ray_dirs = np.empty((2, n_rays))
    np.cos(angles, out=ray_dirs[0])
    np.sin(angles, out=ray_dirs[1])
    # One matmul rotates every ray direction into every box frame.
    dirs = (rot.reshape(2 * n_boxes, 2) @ ray_dirs).reshape(2, n_boxes, n_rays)
    # Batched (1, 2) @ (2, 1) products: the origin offset in each box frame,
    # shaped (2, N, 1) to broadcast against the rays.
    local_origin = (rot[:, :, None, :] @ (origin - centers)[:, :, None])[..., 0]
    half_extent = np.empty((2, n_boxes, 1))
    np.multiply(lengths, 0.5, out=half_extent[0, :, 0])
    np.multiply(widths, 0.5, out=half_extent[1, :, 0])

    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        # A zero direction component (ray parallel to a slab) divides to
        # +-inf, which is exactly the unbounded slab interval when the origin
        # is between the slab planes and an empty one when it is outside. 0/0
        # (origin exactly on a slab plane, ray along it) gives NaN, which
        # fmin/fmax discard, so no explicit parallel-ray branch is needed.
        # Tiny components may overflow to inf, which is equally right.
        t_lo = np.divide(-half_extent - local_origin, dirs)
        t_hi = np.divide(half_extent - local_origin, dirs, out=dirs)
    slab_near = np.fmin(t_lo, t_hi)
    slab_far = np.fmax(t_lo, t_hi, out=t_lo)
    # fmax/fmin again, so a NaN bound of a degenerate zero-size box cannot
    # leak into the result.
    t_near = np.fmax(slab_near[0], slab_near[1], out=slab_near[0])
    t_far = np.fmin(slab_far[0], slab_far[1], out=slab_far[0])

    # Clamping the entry at 0 folds "box behind the ray" (t_far < 0) and
    # "origin inside the box" (t_near < 0 <= t_far, range 0) into the single
    # miss test t_near > t_far.
    np.maximum(t_near, 0.0, out=t_near)
    np.copyto(t_near, max_range, where=t_near > t_far)
    ranges = t_near.min(axis=0)
    return np.minimum(ranges, max_range, out=ranges)


def boxes_overlap(
    center: ArrayLike,
    *,
    heading: float,
    length: float,
    width: float,
    centers: ArrayLike,
    headings: ArrayLike,
    lengths: ArrayLike,
    widths: ArrayLike,
) -> np.ndarray:
    """Tests one oriented box against N oriented boxes for overlap.

    Uses the separating-axis theorem: two rectangles are disjoint if and only
    if their projections are disjoint on one of the four edge normals (two
    per box). Everything is expressed in the frame of the single box, so only
    the relative heading of each other box is needed.

    Touching counts as overlap: boxes are reported as overlapping when the
    penetration depth on every axis is >= 0, so boxes sharing an edge or a
    corner overlap. Being a floating-point comparison, exact contact of
    rotated boxes may fall on either side by rounding.

    Args:
        center: Center of the single box, shape (2,).
        heading: Its heading in radians, counter-clockwise from +x.
        length: Its extent along the heading.
        width: Its extent across the heading.
        centers: Centers of the other boxes, shape (N, 2). N may be 0.
        headings: Their headings in radians, shape (N,).
        lengths: Their extents along their heading, shape (N,).
        widths: Their extents across their heading, shape (N,).

    Returns:
        Boolean array of shape (N,), True where the boxes overlap.

    Raises:
        ValueError: If the input shapes are inconsistent.
    """
    center = _as_array("center", center, (2,), "(2,)")
    heading = float(_as_array("heading", heading, (), "() (a scalar)"))
    half_l = 0.5 * float(_as_array("length", length, (), "() (a scalar)"))
    half_w = 0.5 * float(_as_array("width", width, (), "() (a scalar)"))
    centers, headings, lengths, widths = _as_boxes(centers, headings, lengths, widths)

    # Offset of each other box in the single box's frame.
    cos_a = math.cos(heading)
    sin_a = math.sin(heading)
    rel = centers - center
    dx = rel[:, 0] * cos_a + rel[:, 1] * sin_a
    dy = rel[:, 1] * cos_a - rel[:, 0] * sin_a

    # |cos| and |sin| of the relative heading give the projections of one
    # box's half-extents onto the other box's axes.
    rel_heading = headings - heading
    cos_r = np.cos(rel_heading)
    sin_r = np.sin(rel_heading)
    abs_c = np.abs(cos_r)
    abs_s = np.abs(sin_r)
    other_l = 0.5 * lengths
    other_w = 0.5 * widths

    # Each line: |center offset on axis| <= sum of the two projected radii.
    overlap = np.abs(dx) <= half_l + other_l * abs_c + other_w * abs_s
    overlap &= np.abs(dy) <= half_w + other_l * abs_s + other_w * abs_c
    overlap &= np.abs(dx * cos_r + dy * sin_r) <= other_l + half_l * abs_c + half_w * abs_s
    overlap &= np.abs(dy * cos_r - dx * sin_r) <= other_w + half_l * abs_s + half_w * abs_c
    return overlap
