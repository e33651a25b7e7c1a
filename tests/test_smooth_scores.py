"""scripts/smooth_scores.py: a view's score weighted by its neighbours'."""

from __future__ import annotations

import numpy as np

from scripts import smooth_scores as ss


def test_kernel_average_of_neighbours():
    pos = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.2, 0, 0], [1.0, 0, 0]])
    scores = np.array([1.0, 0.0, 1.0, 0.5])
    out, sigma = ss.smooth(pos, scores, 1.0)
    assert np.isclose(sigma, 0.1)  # the median nearest-neighbour distance
    w = np.exp(-0.5)  # weight of a neighbour one sigma away
    np.testing.assert_allclose(out[1], 2 * w / (1 + 2 * w))
    assert out[0] < 1.0 and out[1] > 0.0  # the lucky and the unlucky view meet in between
    assert abs(out[3] - 0.5) < 1e-12  # an isolated view keeps its score
    # a wide kernel tends to the mean
    wide, _ = ss.smooth(pos, scores, 1e4)
    np.testing.assert_allclose(wide, scores.mean())
