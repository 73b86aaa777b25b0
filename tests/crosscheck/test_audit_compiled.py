"""The audit's block passes compiled (_auditc.c, audit_compiled) against
numpy's, bit for bit: every output of the kernel is compared with the numpy
expression metrics.Audit._add_bounded evaluates, on made-up blocks with
NaN, infinities, rows nobody hears, rows that hear nobody, a strided z (a
view of the reference's window) and blocks of 2 to 400 columns (summaries
of whole runs both ways: tests/unit/test_audit_bounded.py)."""

import math

import numpy as np
import pytest

from ppcnet import audit_compiled

pytestmark = pytest.mark.skipif(not audit_compiled.available(), reason="ppcnet._auditc not built")


def _graph(rng, n):
    A = (rng.random((n, n)) < 3.0 / n) * rng.random((n, n))
    np.fill_diagonal(A, 0.0)
    A[0] = 0.0                                            # a row that hears nobody
    b = (rng.random(n) < 0.3) * rng.random(n)
    return A, b, A.sum(axis=1) + b


def _a_sparse(A, x):
    """Graph.a_sparse, its slots from Graph._a_slots."""
    rows, cols = np.nonzero(A)
    first = np.searchsorted(rows, rows, "left")
    rank = np.arange(rows.size) - first
    out = np.zeros(x.shape)
    for j in range(int(rank.max(initial=-1)) + 1):
        r, c = rows[rank == j], cols[rank == j]
        part = x[c]
        part *= A[r, c][:, None]
        if j:
            out[r] += part
        else:
            out[r] = part
    return out


def _top(x):
    return np.maximum(x.max(axis=1), -x.min(axis=1))


def _same(a, b):
    return np.asarray(a).tobytes() == np.asarray(b).tobytes()


def _same_extremum(a, b):
    """The same maxima (minima) but for a zero's sign, which numpy's SIMD
    reduction picks its own way: they only enter Audit._settled_rows' bound
    (peak (1 + 8u) + ...) and the order of its comparisons, alike for -0 and 0."""
    return _same(np.asarray(a) + 0.0, np.asarray(b) + 0.0)


@pytest.mark.parametrize("n, T, seed", [(1, 2, 0), (3, 7, 1), (64, 2, 2), (100, 3, 3),
                                        (257, 33, 4), (400, 262, 5), (1000, 26, 6)])
@pytest.mark.parametrize("special", [False, True])
def test_the_kernel_gives_numpys_values(n, T, seed, special):
    rng = np.random.default_rng(seed)
    A, b, h = _graph(rng, n)
    window = rng.normal(size=(n, T + 9)) * 3.0
    z = window[:, 4:4 + T]                                 # rows of a wider window
    zhat = z + rng.normal(size=(n, T)) * 0.1
    s = np.abs(rng.normal(size=(n, T))) * 1e-2
    rho = rng.random((n, T)) + 0.5
    z0, zhat0 = rng.normal(size=T), rng.normal(size=T)
    if special:
        zhat[n // 2, T // 2] = math.nan
        z[n - 1, 0] = math.inf
        s[n // 3, T - 1] = math.nan
        rho[0, 0] = -math.inf
    offsets, extras = rng.random((2, n)), rng.random((2, n))
    thresholds = rng.random((2, n)) * 1e-2
    rows, cols = np.nonzero(A)
    starts = np.searchsorted(rows, np.arange(n + 1)).astype(np.int64)
    out = (np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty((2, n)),
           np.empty((2, n)), np.empty(T), np.empty((2, T)), np.empty(n), np.zeros(2, np.int64))
    with np.errstate(all="ignore"):
        audit_compiled._auditc.block(z, zhat, s, rho, z0, zhat0, h, b, starts,
                                     cols.astype(np.int64), A[rows, cols].copy(), offsets,
                                     extras, thresholds, True, out)
        samp_max, samp_low, z_top, zhat_top, d_top, cont_max, cont_low, leader, bound, s_max, \
            s_count = out
        # _add_bounded's expressions, in its order
        varrho = rho + s
        d = z - z0[None, :]
        near = _a_sparse(A, zhat)
        np.subtract(h[:, None] * z, near, out=near)
        near -= b[:, None] * zhat0[None, :]
        np.abs(near, out=near)
        near /= varrho
        assert _same_extremum(samp_max, near.max(axis=1))
        assert _same_extremum(samp_low, varrho.min(axis=1))
        assert all(_same_extremum(a, _top(x)) for a, x in ((z_top, z), (zhat_top, zhat), (d_top, d)))
        cont = _a_sparse(A, d)
        np.subtract(h[:, None] * d, cont, out=cont)
        np.abs(cont, out=cont)
        for k in range(2):
            wide = varrho + offsets[k][:, None]
            assert _same_extremum(cont_max[k], (cont / wide).max(axis=1))
            assert _same_extremum(cont_low[k], wide.min(axis=1))
            assert _same(bound[k], np.linalg.norm(rho + extras[k][:, None], axis=0))
            assert s_count[k] == int((s > thresholds[k][:, None]).sum())
        assert _same(leader, np.linalg.norm(d, axis=0)) and _same_extremum(s_max, s.max(axis=1))
    if special:
        assert math.isnan(zhat_top[n // 2]) and math.isnan(s_max[n // 3])
        heard = np.flatnonzero(A[:, n // 2])           # the rows that hear the NaN
        assert all(math.isnan(samp_max[r]) for r in heard)


def test_bad_arguments_raise_not_crash():
    n, T = 4, 3
    f = np.zeros((n, T))
    v = np.zeros(n)
    good = [f, f, f, f, np.zeros(T), np.zeros(T), v, v, np.zeros(n + 1, np.int64),
            np.zeros(0, np.int64), np.zeros(0), np.zeros((1, n)), np.zeros((1, n)),
            np.zeros((1, n)), True]
    out = (v.copy(), v.copy(), v.copy(), v.copy(), v.copy(), np.zeros((1, n)), np.zeros((1, n)),
           np.zeros(T), np.zeros((1, T)), v.copy(), np.zeros(1, np.int64))
    audit_compiled._auditc.block(*good, out)                          # the good call runs
    for k, bad in [(0, np.zeros((n, T), np.float32)), (2, np.zeros((n, T + 1))),
                   (0, np.zeros((n, 2 * T))[:, ::2]), (8, np.array([0, 0, 0, 0, 1])),
                   (9, np.array([7], np.int64))]:
        args = list(good)
        args[k] = bad
        if k == 9:
            args[8], args[10] = np.array([0, 1, 1, 1, 1], np.int64), np.zeros(1)
        with pytest.raises((TypeError, ValueError)):
            audit_compiled._auditc.block(*args, out)
    with pytest.raises(TypeError):
        audit_compiled._auditc.block(*good)
    wide = np.zeros((2, 2 * n))
    for k, bad in [(11, wide[:, :n]), (12, wide[:, ::2][:, :n]), (13, np.broadcast_to(v, (2, n)))]:
        args = list(good)                                 # side arrays read as [k n + r]
        args[k] = bad
        with pytest.raises((TypeError, ValueError)):
            audit_compiled._auditc.block(*args, out)
    strided = list(out)
    strided[6] = np.zeros((2, 2 * n))[:1, ::2]            # cont_low, not its rows packed
    with pytest.raises((TypeError, ValueError)):
        audit_compiled._auditc.block(*good, tuple(strided))
