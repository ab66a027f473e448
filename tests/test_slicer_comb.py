"""Combing: a travel whose straight line would leave the layer's region goes round through a point
inside it, unretracted; one that no single point inside can route, or between islands, still retracts."""

from __future__ import annotations

import cv2
import numpy as np

from slicer.paths.travel import _inside_along, comb


def _walls(mask):
    inner = cv2.erode(mask.view(np.uint8), np.ones((5, 5), np.uint8))
    contours, _ = cv2.findContours(inner, cv2.RETR_LIST, cv2.CHAIN_APPROX_SIMPLE)
    return [[(c.reshape(-1, 2).astype(np.float64), 1) for c in contours]]


def _inside_reference(mask, a, b):
    """Every point of a → b, each tenth of a pixel, on a pixel of the mask (the slow, plain way)."""
    for t in np.linspace(0, 1, int(np.hypot(*(b - a)) * 10) + 2):
        x, y = np.rint(a + t * (b - a)).astype(int)
        if not mask[y, x]:
            return False
    return True


def test_a_travel_across_the_corner_of_an_l_goes_round_through_the_l():
    mask = np.zeros((60, 80), bool)
    mask[10:50, 10:25] = mask[35:50, 10:70] = True  # an L: the straight line between its tips cuts the corner
    points = np.array([[17.0, 30.0], [17.0, 14.0], [65.0, 42.0], [50.0, 42.0]])
    starts = np.array([0, 2, 4])
    assert not _inside_reference(mask, points[1], points[2])
    out, via = comb(points, starts, mask, _walls(mask), np.array([17.0, 30.0]), np.array([False, True]))
    assert not out[1] and np.isfinite(via[1]).all()
    assert _inside_reference(mask, points[1], via[1]) and _inside_reference(mask, via[1], points[2])


def test_a_travel_round_a_u_needs_more_than_one_via_and_retracts():
    mask = np.zeros((60, 80), bool)
    mask[10:50, 10:25] = mask[10:50, 55:70] = mask[40:50, 10:70] = True  # no one point sees both tips
    points = np.array([[17.0, 30.0], [17.0, 14.0], [62.0, 14.0], [62.0, 30.0]])
    out, via = comb(points, np.array([0, 2, 4]), mask, _walls(mask), np.array([17.0, 30.0]), np.array([False, True]))
    assert out[1] and np.isnan(via[1]).all()


def test_a_travel_between_islands_still_retracts():
    mask = np.zeros((60, 80), bool)
    mask[10:50, 10:25] = mask[10:50, 55:70] = True
    points = np.array([[17.0, 30.0], [17.0, 14.0], [62.0, 14.0], [62.0, 30.0]])
    out, via = comb(points, np.array([0, 2, 4]), mask, _walls(mask), np.array([17.0, 30.0]), np.array([False, True]))
    assert out[1] and np.isnan(via[1]).all()


def test_inside_along_matches_the_plain_reference():
    rng = np.random.default_rng(5)
    mask = rng.random((40, 40)) < 0.9
    mask = cv2.morphologyEx(mask.view(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)).view(bool)
    a, b = rng.uniform(2, 37, (300, 2)), rng.uniform(2, 37, (300, 2))
    got = _inside_along(mask, a, b)
    want = np.array([_inside_reference(mask, p, q) for p, q in zip(a, b)])
    # Sampled every pixel and a half, a segment may clip a pixel's corner unseen: never the other way.
    assert not (want & ~got).any()
    assert (got == want).mean() > 0.9
