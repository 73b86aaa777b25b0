import numpy as np

from ppcnet.graph import Graph


def test_paper_graph_matrices(paper):
    g = paper.graph
    assert g.ids == (1, 2, 3, 4, 5, 6)
    assert g.b.tolist() == [1, 1, 0, 0, 0, 0]
    assert g.A[2, 0] == g.A[3, 0] == g.A[4, 1] == g.A[5, 1] == 1.0
    assert g.A.sum() == 4
    assert np.allclose(g.W, g.L + g.B)
    assert g.h.tolist() == [1.0] * 6
    assert round(g.sigma_min, 7) == 0.5176381
    assert list(paper.delta.values()) == [0.01] * 6
    assert g.in_weights(4) == {1: 1.0}
    assert g.out_neighbours(0) == (1, 2)


def test_unreachable_followers_are_named():
    g = Graph((1, 2, 3), ((0, 1, 1.0), (2, 3, 1.0), (3, 2, 1.0)))
    assert g.unreachable() == [2, 3]


def test_delta_sums_weighted_in_thresholds():
    g = Graph((1, 2), ((0, 1, 2.0), (1, 2, 0.5), (0, 2, 1.0)))
    assert g.delta({0: 0.1, 1: 0.02, 2: 9.0}).tolist() == [0.2, 0.5 * 0.02 + 0.1]
