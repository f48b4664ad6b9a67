"""Line of sight between the UAV's cells and the ground users, tested exactly against cuboids.

A link from the centre of cell (x, y) at the UAV's altitude to a user on the ground is shadowed when
the straight segment between them passes through the interior of an obstacle (an axis-aligned box
from the ground to its height). The test is the slab method: the segment's parameter interval inside
each of the three slabs is intersected; the segment crosses the open box when what is left has
positive length inside [0, 1]. Touching a face, an edge or a corner is not a crossing.
"""

from __future__ import annotations

import numpy as np
from numba import njit


def segments_cross_boxes(start: np.ndarray, end: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """True where segment start[i] -> end[i] passes through the interior of any box.

    start, end: arrays [..., 3]; boxes: array [M, 6] of (x0, y0, z0, x1, y1, z1).
    Returns a bool array of shape start.shape[:-1].
    """
    start = np.asarray(start, dtype=np.float64)
    end = np.asarray(end, dtype=np.float64)
    shape = np.broadcast_shapes(start.shape, end.shape)[:-1]
    if len(boxes) == 0:
        return np.zeros(shape, dtype=bool)
    a = start[..., None, :]  # [..., 1, 3]
    d = (end - start)[..., None, :]
    lo = boxes[:, :3]  # [M, 3]
    hi = boxes[:, 3:]
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - a) / d
        t2 = (hi - a) / d
    parallel = d == 0.0
    inside_slab = (a > lo) & (a < hi)  # a segment parallel to a slab crosses it only from inside
    t_enter = np.where(parallel, np.where(inside_slab, -np.inf, np.inf), np.minimum(t1, t2))
    t_exit = np.where(parallel, np.where(inside_slab, np.inf, -np.inf), np.maximum(t1, t2))
    enter = np.maximum(t_enter.max(axis=-1), 0.0)
    leave = np.minimum(t_exit.min(axis=-1), 1.0)
    return (leave > enter + 1e-12).any(axis=-1)


def ground_segments_cross_boxes(start: np.ndarray, end: np.ndarray, footprints: np.ndarray) -> np.ndarray:
    """True where ground segment start[i] -> end[i] ([n, 2] each) passes through the interior of any footprint
    (x0, y0, x1, y1) of `footprints` [M, 4]: the verdict of `segments_cross_boxes` on the segments at z = 0 and the
    footprints as boxes around the ground, compiled. A point (start = end) crosses a footprint when it lies strictly
    inside it. The scenario's geometry check asks this of every route waypoint and walk (10 users of 4,096
    waypoints against 4,096 obstacles are 170 million pairs: 0.3 s here, minutes in numpy's temporaries)."""
    start = np.ascontiguousarray(start, dtype=np.float64).reshape(-1, 2)
    end = np.ascontiguousarray(end, dtype=np.float64).reshape(-1, 2)
    footprints = np.ascontiguousarray(footprints, dtype=np.float64).reshape(-1, 4)
    out = np.zeros(len(start), dtype=np.bool_)
    if len(start) and len(footprints):
        order = np.argsort(footprints[:, 0], kind="stable")  # by x0: a segment stops at the first box past it
        _ground_cross(start, end, np.ascontiguousarray(footprints[order]), out)
    return out


@njit(cache=True, error_model="numpy")
def _ground_cross(start, end, boxes, out):
    """The slab method of `segments_cross_boxes`, operation for operation (so the same floats and the same verdict),
    in two dimensions: the z slab of a ground segment against a box around the ground is (-inf, inf). A box that
    the segment's bounding box does not overlap is skipped first: its slab test could not say crossed either (the
    rounding of a - lo and b - a is monotone, so t stays >= 1 or <= 0 on that axis). `boxes` sorted by x0."""
    n, m = start.shape[0], boxes.shape[0]
    for i in range(n):
        ax, ay = start[i, 0], start[i, 1]
        dx, dy = end[i, 0] - ax, end[i, 1] - ay
        lo_x, hi_x = min(ax, end[i, 0]), max(ax, end[i, 0])
        lo_y, hi_y = min(ay, end[i, 1]), max(ay, end[i, 1])
        for j in range(m):
            x0, y0, x1, y1 = boxes[j, 0], boxes[j, 1], boxes[j, 2], boxes[j, 3]
            if x0 >= hi_x:
                break  # this box and every later one lie at or past the segment's right end
            if x1 <= lo_x or y1 <= lo_y or y0 >= hi_y:
                continue
            if dx == 0.0:
                inside = ax > x0 and ax < x1
                ex, lx = (-np.inf, np.inf) if inside else (np.inf, -np.inf)
            else:
                t1, t2 = (x0 - ax) / dx, (x1 - ax) / dx
                ex, lx = min(t1, t2), max(t1, t2)
            if dy == 0.0:
                inside = ay > y0 and ay < y1
                ey, ly = (-np.inf, np.inf) if inside else (np.inf, -np.inf)
            else:
                t1, t2 = (y0 - ay) / dy, (y1 - ay) / dy
                ey, ly = min(t1, t2), max(t1, t2)
            enter = max(max(ex, ey), 0.0)
            leave = min(min(lx, ly), 1.0)
            if leave > enter + 1e-12:
                out[i] = True
                break


def shadow_map(
    width: int, height: int, cell_size: float, altitude: float, users: np.ndarray, obstacles: np.ndarray
) -> np.ndarray:
    """bool [K, width, height]: True where cell (x, y) has no line of sight to user k.

    Grid coordinates are in cells (cell (i, j) spans [i, i+1] x [j, j+1]); the altitude and obstacle
    heights are in metres and are converted to cells with `cell_size`, so the geometry is exact.
    """
    users = np.asarray(users, dtype=np.float64).reshape(-1, 2)
    obstacles = np.asarray(obstacles, dtype=np.float64).reshape(-1, 5)
    xs = np.arange(width) + 0.5
    ys = np.arange(height) + 0.5
    cx, cy = np.meshgrid(xs, ys, indexing="ij")
    z = altitude / cell_size
    start = np.stack([cx, cy, np.full_like(cx, z)], axis=-1)[None]  # [1, W, H, 3]
    end = np.zeros((len(users), 1, 1, 3))
    end[:, 0, 0, :2] = users
    boxes = np.zeros((len(obstacles), 6))
    boxes[:, 0:2] = obstacles[:, 0:2]
    boxes[:, 3:5] = obstacles[:, 2:4]
    boxes[:, 5] = obstacles[:, 4] / cell_size
    return segments_cross_boxes(start, end, boxes)
