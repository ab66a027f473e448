"""Variable-width walls (slicer/paths/widths.py) against strips of known width."""

import numpy as np
import pytest

from slicer import layers as L
from slicer.paths.widths import WALL_FLOW_MAX, wall_widths

W_PX = 8.0


def _strip_walls(width_px: float, k: int = 0):
    """A long horizontal strip ``width_px`` wide (pixel centres), wall ``k``'s loops and their widths."""
    mask = np.zeros((80, 240), bool)
    top = 40 - width_px / 2
    rows = (np.arange(80) + 0.5 > top) & (np.arange(80) + 0.5 < top + width_px)
    mask[rows, 20:220] = True
    dist = L.inside_distance_px(mask)
    loops = L.iso_contours_px(dist, (k + 0.5) * W_PX, max_dev_px=0.2, min_seg_px=0)
    moved, shares = wall_widths(dist, loops, k, W_PX)
    return np.concatenate(loops), np.concatenate(moved), np.concatenate(shares), top


@pytest.mark.parametrize("width_roads", [2.2, 2.5, 2.8])
def test_the_outer_wall_of_a_strip_too_thin_for_another_road_widens_to_close_its_middle(width_roads):
    before, after, share, top = _strip_walls(width_roads * W_PX)
    middle = np.abs(before[:, 0] - 120) < 60  # away from the strip's ends
    # Half the strip each side: R - 0 roads, up to 1.5.
    assert np.allclose(share[middle], min(WALL_FLOW_MAX, width_roads / 2), atol=0.06)
    # The road's outer side stays where it was: the centre moved inward by half the extra width.
    moved = np.abs(after[middle, 1] - before[middle, 1])
    assert np.allclose(moved, 0.5 * (share[middle] - 1) * W_PX, atol=0.05)
    assert (np.abs(after[middle, 1] - 40) < np.abs(before[middle, 1] - 40) + 1e-6).all()


def test_walls_in_a_wide_region_or_with_room_for_the_next_wall_keep_their_width():
    _, _, share, _ = _strip_walls(10 * W_PX)
    assert np.allclose(share, 1.0)
    _, _, share, _ = _strip_walls(3.5 * W_PX)  # room for wall 1: wall 0 is not the innermost
    before, _, _, _ = _strip_walls(3.5 * W_PX)
    assert np.allclose(share[np.abs(before[:, 0] - 120) < 60], 1.0)


def test_an_inner_wall_widens_against_the_wall_outside_it():
    before, after, share, _ = _strip_walls(4.5 * W_PX, k=1)
    middle = np.abs(before[:, 0] - 120) < 60
    assert np.allclose(share[middle], 1.25, atol=0.06)  # R = 2.25 roads, less the outer wall's one
