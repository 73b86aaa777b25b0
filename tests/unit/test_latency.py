"""transport/latency.py: every draw a pure function of (seed, sender,
receiver, seq); in-order release per edge."""

import hashlib
import math
import random

import pytest

from ppcnet.transport.latency import LatencyModel, LinkModel, draw, release, uniforms


def test_a_draw_is_the_documented_hash_of_its_four_integers():
    d = hashlib.blake2b(b"3,1,4,15", digest_size=16).digest()
    u = ((int.from_bytes(d[:8], "little") >> 11) / 2**53,
         (int.from_bytes(d[8:], "little") >> 11) / 2**53)
    assert uniforms(3, 1, 4, 15) == u
    link = LinkModel(0.01, 0.005, 0.02)
    want = None if u[0] < 0.02 else 0.01 + u[1] * 0.005
    assert draw(link, 3, 1, 4, 15) == want


def test_draws_do_not_depend_on_the_order_they_are_made_in():
    lm = LatencyModel(LinkModel(0.01, 0.005, 0.2), {(0, 2): LinkModel(0.5)}, seed=9)
    keys = [(q, i, k) for q in range(3) for i in range(3) for k in range(1, 50)]
    first = {key: lm.draw(*key) for key in keys}
    random.Random(1).shuffle(keys)
    assert {key: lm.draw(*key) for key in keys} == first
    assert all(first[0, 2, k] == 0.5 for k in range(1, 50))          # the edge's own model
    # another seed, sender, receiver or seq: another draw
    other = LatencyModel(LinkModel(0.01, 0.005, 0.2), seed=10)
    assert sum(other.draw(*key) != first[key] for key in first if key[:2] != (0, 2)) > 0.9 * len(
        [k for k in first if k[:2] != (0, 2)])


def test_loss_and_jitter_have_their_rates():
    link = LinkModel(0.01, 0.004, 0.25)
    ds = [draw(link, 5, 1, 2, k) for k in range(1, 20001)]
    lost = ds.count(None) / len(ds)
    kept = [d for d in ds if d is not None]
    assert abs(lost - 0.25) < 0.02
    assert min(kept) >= 0.01 and max(kept) <= 0.014
    assert abs(sum(kept) / len(kept) - 0.012) < 1e-4


def test_a_zero_link_model_draws_nothing(monkeypatch):
    import ppcnet.transport.latency as lat

    def no(*a):
        raise AssertionError("drawn")
    monkeypatch.setattr(lat, "uniforms", no)
    assert draw(LinkModel(), 1, 0, 1, 5) == 0.0
    assert LatencyModel(seed=4).draw(0, 1, 7) == 0.0
    assert LatencyModel(LinkModel(0.1, 0.1, 0.5)).draw(0, 1, 0) == 0.0   # t = 0 samples


@pytest.mark.parametrize("t, d, prev, want", [
    (1.0, 0.5, -math.inf, 1.5), (1.0, 0.5, 1.2, 1.5), (1.0, 0.1, 1.5, 1.5), (1.0, 0.0, 1.0, 1.0)])
def test_release_is_no_earlier_than_the_previous_sample_of_the_edge(t, d, prev, want):
    assert release(t, d, prev) == want
