import numpy as np
import pytest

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


def _fleet(n, horizon=1.0):
    from ppcnet import generate
    from ppcnet.scenario import from_dict
    return from_dict(generate.scenario(n, "random", 3, horizon=horizon))


def _sigma_jobs():
    import threading
    return [t for t in threading.enumerate() if t.name == "ppcnet-sigma-min"]


def test_sigma_min_meanwhile_gives_sigma_mins_own_value():
    """graph.sigma_min_meanwhile: W's SVD on a thread of its own from
    SIGMA_THREAD_FROM followers on; after its join the graph holds the very
    value sigma_min computes in the caller's thread."""
    from ppcnet import graph
    sc = _fleet(graph.SIGMA_THREAD_FROM)
    g, alone = sc.graph, _fleet(graph.SIGMA_THREAD_FROM).graph
    ready = graph.sigma_min_meanwhile(g)
    assert _sigma_jobs() or "sigma_min" in g.__dict__          # started (or done already)
    ready()
    assert not _sigma_jobs() and "sigma_min" in g.__dict__
    assert repr(g.sigma_min) == repr(alone.sigma_min)
    assert graph.sigma_min_meanwhile(g)() is None               # known: nothing started again


def test_sigma_min_meanwhile_starts_nothing_for_a_small_fleet():
    from ppcnet import graph
    g = _fleet(graph.SIGMA_THREAD_FROM - 1).graph
    graph.sigma_min_meanwhile(g)()
    assert "sigma_min" not in g.__dict__ and not _sigma_jobs()


def test_a_failed_svd_on_the_thread_is_raised_where_sigma_min_is_read(monkeypatch, capsys):
    import numpy as np
    from ppcnet import graph

    def broken(*args, **kwargs):
        raise np.linalg.LinAlgError("SVD did not converge")
    monkeypatch.setattr(np.linalg, "svd", broken)
    g = _fleet(graph.SIGMA_THREAD_FROM).graph
    graph.sigma_min_meanwhile(g)()
    assert "sigma_min" not in g.__dict__
    with pytest.raises(np.linalg.LinAlgError):
        print(g.sigma_min)
    assert capsys.readouterr().err == ""                        # no traceback from the thread


def test_simulate_with_the_svd_meanwhile_gives_the_same_summary(monkeypatch):
    """api.reference certifies at the first block, the SVD meanwhile: the
    same summary as with the thread off."""
    from ppcnet import graph
    from ppcnet.api import _injected, reference
    from ppcnet.certificate import certify
    before = certify(_fleet(300, horizon=0.5))            # made before any run, as it was
    out = []
    for start in (graph.SIGMA_THREAD_FROM, 10**9):
        monkeypatch.setattr(graph, "SIGMA_THREAD_FROM", start)
        sc = _fleet(300, horizon=0.5)
        r = reference(sc, _injected(sc, None, 0, None), keep_samples=False)
        s = dict(r.summary)
        s.pop("wall_time")
        out.append((s, r.certificate.sigma_min))
        assert r.certificate == before
    assert out[0] == out[1] and repr(out[0][1]) == repr(out[1][1]) == repr(before.sigma_min)
