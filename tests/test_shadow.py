"""The shadow map of the paper scenario (Fig. 2) and the exact 3-D line-of-sight test behind it."""

import numpy as np
import pytest

from uavbs_marl import Scenario
from uavbs_marl.envs.shadow import segments_cross_boxes

# The expected shadow map of the paper scenario, row y = 14 at the top, column x = 0 on the left:
#   .  line of sight to both users        1  shadowed for user 1 (5, 12) only
#   2  shadowed for user 2 (12, 8) only   B  shadowed for both (the figure's darker gray)
#   #  inside the obstacle [9, 11] x [3, 7] (not a free cell; the segment from a centre inside
#      the footprint runs inside the solid at once, so it is shadowed for both users)
# Derived independently of shadow.py: the obstacle is as tall as the UAV altitude, so along the
# segment from the UAV (z = H) to a user (z = 0) the height is below H everywhere except at the UAV
# end; the 3-D link is therefore blocked iff its 2-D projection, from the cell centre to the user,
# runs through the OPEN footprint for a positive length. That 2-D rule was evaluated by hand-written
# exact rational arithmetic (Liang-Barsky with fractions.Fraction) to draw this picture, and
# `_shadow_2d_by_sampling` below re-derives it by dense sampling in every test run.
#
# Against the description of Fig. 2 in figures.md ("all of it lies below y = 7, on both sides of the
# obstacle and below it; a darker gray marks cells shadowed for both users"): 0 cells contradict it.
# That count is honest but weak: the description only constrains regions (the figure itself is not
# available as an image), so it cannot confirm individual cells; the picture below is what the
# paper's geometry implies, and `test_paper_shadow_matches_description` checks the regions.
PAPER_SHADOW = """
...............
...............
...............
...............
...............
...............
...............
...............
........2##1...
.....2222##11..
..2222222##111.
222222222##1111
222222222BB1111
2222222222B1111
222222222211111
"""


def _picture_to_maps(picture: str) -> np.ndarray:
    rows = picture.strip().splitlines()
    height, width = len(rows), len(rows[0])
    out = np.zeros((2, width, height), dtype=bool)
    for r, line in enumerate(rows):
        y = height - 1 - r
        for x, ch in enumerate(line):
            out[0, x, y] = ch in "1B#"
            out[1, x, y] = ch in "2B#"
    return out


def _shadow_2d_by_sampling(width, height, users, footprint, n=4001, margin=1e-9) -> np.ndarray:
    """2-D rule by brute force: is any of n points along centre->user strictly inside the footprint?"""
    x0, y0, x1, y1 = footprint
    s = np.linspace(0.0, 1.0, n)
    out = np.zeros((len(users), width, height), dtype=bool)
    for k, (ux, uy) in enumerate(users):
        for x in range(width):
            for y in range(height):
                px = x + 0.5 + s * (ux - x - 0.5)
                py = y + 0.5 + s * (uy - y - 0.5)
                inside = (px > x0 + margin) & (px < x1 - margin) & (py > y0 + margin) & (py < y1 - margin)
                out[k, x, y] = inside.any()
    return out


def test_picture_is_the_2d_rule():
    sc = Scenario.paper()
    sampled = _shadow_2d_by_sampling(15, 15, sc.users.tolist(), (9, 3, 11, 7))
    np.testing.assert_array_equal(_picture_to_maps(PAPER_SHADOW), sampled)


def test_paper_shadow_map_cell_by_cell():
    sc = Scenario.paper()
    got = sc.shadow_map()
    want = _picture_to_maps(PAPER_SHADOW)
    assert got.shape == (2, 15, 15) and got.dtype == bool
    diff = [(k, x, y) for k, x, y in zip(*np.nonzero(got != want))]
    assert diff == [], f"cells (user, x, y) that differ from the expected picture: {diff}"


def test_paper_shadow_matches_description():
    sc = Scenario.paper()
    shadow = sc.shadow_map() & sc.free_mask[None]  # the gray area of the figure: free cells only
    any_shadow = shadow.any(axis=0)
    xs, ys = np.nonzero(any_shadow)
    assert ys.max() < 7, "all of the gray area lies below y = 7"
    assert (xs < 9).any() and (xs >= 11).any(), "shadow on both sides of the obstacle (x < 9 and x > 10)"
    assert (ys < 3).any(), "shadow below the obstacle"
    # below the obstacle itself (x in 9..10, y < 3)
    assert any_shadow[9:11, :3].any()
    both = shadow.all(axis=0)
    assert both.any(), "the darker gray: cells shadowed for both users"
    assert (np.nonzero(both)[1] < 3).all(), "the doubly shadowed cells lie below the obstacle"
    # The learned trajectory of Fig. 2 "avoids flying through the shadowed area": the cells read off
    # the figure have line of sight, except the start column (0, 0)..(0, 3), which lies in user 2's
    # shadow and cannot be avoided, and (2, 4), whose link to user 2 cuts the obstacle's corner
    # [9, 9.29] x [6.9, 7] (a grazing shadow that the figure's coarser drawing need not show).
    for cell in [(0, 4), (1, 4), (2, 5), (2, 6), (4, 6), (6, 6), (7, 9), (8, 10), (10, 11)]:
        assert not any_shadow[cell], cell
    assert shadow[1, 0, :4].all() and not shadow[0, 0, :4].any()
    assert shadow[1, 2, 4] and not shadow[0, 2, 4]


def test_shadow_scales_with_cell_size():
    # Same geometry in metres with cells of 2 m: altitude 40 m, obstacle 40 m tall -> same map.
    sc = Scenario.paper()
    sc2 = sc.replace(cell_size=2.0, altitude=40.0, obstacles=np.array([[9.0, 3.0, 11.0, 7.0, 40.0]]))
    np.testing.assert_array_equal(sc2.shadow_map(), sc.shadow_map())


def test_low_obstacle_shadows_a_strict_subset():
    sc = Scenario.paper()
    low = sc.replace(obstacles=np.array([[9.0, 3.0, 11.0, 7.0, 10.0]]))
    tall, short = sc.shadow_map(), low.shadow_map()
    assert (short <= tall).all()
    assert short.sum() < tall.sum()
    # Cell (11, 6) -> user 1 (5, 12) is over the footprint only for the first 0.077..0.091 of the way
    # from the UAV, at z = 20 (1 - u) > 18 m: it passes over a 10 m obstacle.
    assert tall[0, 11, 6] and not short[0, 11, 6]
    # Cell (14, 0) -> user 1 enters the footprint at u = 3.5 / 9.5 (z = 12.6 m) and leaves it through
    # y = 7 at u = 6.5 / 11.5 (z = 8.7 m < 10 m): blocked by the low obstacle too.
    assert tall[0, 14, 0] and short[0, 14, 0]


# ---------------------------------------------------------------------- segments_cross_boxes
UNIT = np.array([[0.0, 0.0, 0.0, 1.0, 1.0, 1.0]])


@pytest.mark.parametrize(
    "start, end, crossed, why",
    [
        ((-1, 0.5, 0.5), (2, 0.5, 0.5), True, "straight through, parallel to four faces inside their slabs"),
        ((-1, -1, -1), (2, 2, 2), True, "diagonal through"),
        ((0.2, 0.3, 0.4), (0.8, 0.7, 0.6), True, "entirely inside"),
        ((0.5, 0.5, 0.5), (3, 3, 3), True, "starts inside"),
        ((-1, 2, 0.5), (2, 2, 0.5), False, "misses (passes beside)"),
        ((-1, 0.5, 1.5), (2, 0.5, 1.5), False, "parallel to the top face, above it"),
        ((-1, 1, 0.5), (2, 1, 0.5), False, "runs along the face y = 1"),
        ((0.5, 2, 0.5), (0.5, 1, 0.5), False, "ends on a face"),
        ((-1, 0.5, 0.5), (0, 0.5, 0.5), False, "ends on a face (head on)"),
        ((-1, 0, 0), (2, 0, 0), False, "runs along an edge"),
        ((0.5, 2, 0), (0.5, 0, 2), False, "crosses an edge line diagonally, touching only the edge"),
        ((0, 2, 2), (2, 0, 0), False, "touches only the corner (1, 1, 1)"),
        ((1.5, 1.5, 1.5), (1, 1, 1), False, "ends on a corner"),
        ((0.5, 0.5, 0.5), (0.5, 0.5, 0.5), True, "zero length, inside the solid"),
        ((2, 2, 2), (2, 2, 2), False, "zero length, outside"),
        ((1, 0.5, 0.5), (1, 0.5, 0.5), False, "zero length, on a face"),
        ((1, 1, 1), (1, 1, 1), False, "zero length, on a corner"),
        ((0.999, 0.5, 0.5), (2, 0.5, 0.5), True, "starts just inside"),
        ((-1, 0.999, 0.5), (2, 0.999, 0.5), True, "just inside a face"),
        ((-1, 1.001, 0.5), (2, 1.001, 0.5), False, "just outside a face"),
    ],
)
def test_segment_cases(start, end, crossed, why):
    assert bool(segments_cross_boxes(np.array(start, float), np.array(end, float), UNIT)) is crossed, why
    # the direction of travel does not matter
    assert bool(segments_cross_boxes(np.array(end, float), np.array(start, float), UNIT)) is crossed, why


def test_high_link_over_low_obstacle():
    low = np.array([[0.0, 0.0, 0.0, 1.0, 1.0, 5.0]])  # footprint [0,1]^2, 5 tall
    uav = np.array([0.5, 0.5, 20.0])
    # leaves the footprint (x = 1) at 0.5/2.5 of the way down: z = 16 > 5, passes over
    assert not segments_cross_boxes(uav, np.array([3.0, 0.5, 0.0]), low)
    # user close behind: leaves the footprint at z = 20 * (1 - 0.5/0.55) = 1.8 < 5, blocked
    assert segments_cross_boxes(uav, np.array([1.05, 0.5, 0.0]), low)
    # a floating box (z in [10, 12]) above the ground does not block a link that passes below it
    floating = np.array([[5.0, -1.0, 10.0, 6.0, 1.0, 12.0]])
    assert not segments_cross_boxes(np.array([0.0, 0.0, 5.0]), np.array([10.0, 0.0, 5.0]), floating)
    assert segments_cross_boxes(np.array([0.0, 0.0, 11.0]), np.array([10.0, 0.0, 11.0]), floating)


def test_broadcasting_and_no_boxes():
    start = np.random.default_rng(0).uniform(-2, 3, size=(3, 4, 3))
    end = np.zeros((1, 1, 3))
    assert segments_cross_boxes(start, end, np.zeros((0, 6))).shape == (3, 4)
    assert not segments_cross_boxes(start, end, np.zeros((0, 6))).any()
    got = segments_cross_boxes(start, end, UNIT)
    assert got.shape == (3, 4)
    # any of several boxes: the result is the OR of the single-box results
    boxes = np.array([[0.0, 0.0, 0.0, 1.0, 1.0, 1.0], [-2.0, -2.0, -2.0, -1.0, 0.0, 0.5]])
    both = segments_cross_boxes(start, end, boxes)
    np.testing.assert_array_equal(
        both, segments_cross_boxes(start, end, boxes[:1]) | segments_cross_boxes(start, end, boxes[1:])
    )


def test_random_segments_against_dense_sampling():
    """Random boxes and segments in general position, against brute-force point sampling.

    Sampling decides a case only with a safety margin: a sample strictly inside the box shrunk by
    1e-3 proves a crossing; no sample inside the box grown by `grow` proves a miss, because samples
    are at most half a step (< 0.003, segments are shorter than 10.4) from any point of the segment,
    so a segment through the box has a sample inside the box grown by 0.003 < grow. The few cases
    that graze the box within these margins are left out and counted.
    """
    rng = np.random.default_rng(12345)
    n_seg, n_samples, shrink, grow = 3000, 2001, 1e-3, 1e-2
    lo = rng.uniform(-1.5, 0.5, size=(n_seg, 3))
    size = rng.uniform(0.3, 2.5, size=(n_seg, 3))
    boxes = np.concatenate([lo, lo + size], axis=1)
    start = rng.uniform(-3, 3, size=(n_seg, 3))
    end = rng.uniform(-3, 3, size=(n_seg, 3))
    s = np.linspace(0, 1, n_samples)[None, :, None]
    pts = start[:, None] + s * (end - start)[:, None]  # [n, S, 3]
    blo, bhi = boxes[:, None, :3], boxes[:, None, 3:]
    hit_shrunk = ((pts > blo + shrink) & (pts < bhi - shrink)).all(-1).any(-1)
    hit_grown = ((pts > blo - grow) & (pts < bhi + grow)).all(-1).any(-1)
    exact = np.array([segments_cross_boxes(start[i], end[i], boxes[i : i + 1]) for i in range(n_seg)])
    decided = hit_shrunk | ~hit_grown
    assert decided.mean() > 0.97
    assert 0.1 < hit_shrunk.mean() < 0.9, "the sample should contain both outcomes in number"
    np.testing.assert_array_equal(exact[decided], hit_shrunk[decided])
    # batched call equals the one-by-one calls (each segment against its own box: use the diagonal)
    batched = segments_cross_boxes(start[:50], end[:50], boxes[:50])  # [50]: each vs all 50 boxes
    per_pair = np.array([[segments_cross_boxes(start[i], end[i], boxes[j : j + 1]) for j in range(50)]
                         for i in range(50)])
    np.testing.assert_array_equal(batched, per_pair.any(axis=1))
