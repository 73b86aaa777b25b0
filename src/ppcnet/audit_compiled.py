"""metrics.Audit._add_bounded with its passes over a block compiled
(_auditc.c, issue 10): one pass over the block's states gives each
follower's largest normalized sampled and actual error (the sparse sums),
its smallest denominators, the largest |z|, |zhat|, |z - z0| and s_i, the
leader error and the eq:leader_result bound's norm at every instant, and
the s_i counts, where numpy makes some twenty passes and temporaries of
N x T values (a block of 1000 followers x 262 columns: about 3 ms). The same decisions
(Audit._settled_rows) and, where a block may hold a new maximum or a
violation, the same dense products as _add_bounded: metrics.py stays the
definition, and tests/crosscheck/test_audit_compiled.py checks the two give
the same values, bit for bit. Only blocks whose rows are contiguous are
taken (takes): np.linalg.norm(x, axis=0) sums an (N, T) block's rows one
after the other, as the kernel does, only where x's rows are its contiguous
axis; with T = 1, or the monitor's grid (monitor.TelemetryGrid.samples:
followers the fast axis), numpy sums pairwise, in another order (a leader
error's last bit differed: fleet200, helper-41's monitor-layout probe), so
those stay numpy's. s_i's row maxima are numpy's too (the sign of a zero
maximum is numpy's SIMD reduction's own); the kernel's other extrema only
enter the bound of Audit._settled_rows, where -0 and 0 decide alike."""

from __future__ import annotations

import numpy as np

try:
    from . import _auditc
except ImportError:                  # no compiler at install time: _add_bounded's numpy
    _auditc = None


def available() -> bool:
    return _auditc is not None


def takes(kernel, part) -> bool:
    """Whether ``kernel`` (None: none built) audits this block: more than
    one column, z's rows contiguous."""
    return (kernel is not None and part.t.size > 1 and part.z.ndim == 2
            and part.z.strides[1] == part.z.itemsize == 8)


def _rows(x: np.ndarray) -> np.ndarray:
    """x as the kernel reads it: float64 rows of contiguous values."""
    x = np.asarray(x, dtype=np.float64)
    return x if x.ndim == 2 and x.strides[1] == 8 else np.ascontiguousarray(x)


class BlockKernel:
    """What the compiled block needs of an Audit, made once: A's nonzeros row
    by row (each row's in order of column: Graph._a_slots' order), and the
    offsets (Delta_i, Delta_i^net), extras (the eq:leader_result bounds'
    Delta + sbar, as Certificate.leader_bound and NetworkConstants.leader_bound
    make them) and thresholds (sbar_i, sbar_i^net) of its audits."""

    def __init__(self, audit):
        g, cert, net = audit.sc.graph, audit.cert, audit.network
        rows, cols = np.nonzero(g.A)                      # row-major: by row, then column
        self.starts = np.searchsorted(rows, np.arange(g.n + 1)).astype(np.int64)
        self.cols = cols.astype(np.int64)
        self.weights = np.ascontiguousarray(g.A[rows, cols], dtype=np.float64)
        self.h, self.b = np.ascontiguousarray(g.h, np.float64), np.ascontiguousarray(g.b, np.float64)
        offsets = [audit.delta[:, 0]]
        extras = [np.array([f.delta + f.sbar for f in cert.followers])]
        thresholds = [audit.sbar[:, 0]]
        if net is not None:
            offsets.append(audit.delta_net[:, 0])
            extras.append(np.array([f.delta_net + f.sbar_net for f in net.followers]))
            thresholds.append(audit.sbar_net_col[:, 0])
        self.offsets, self.extras, self.thresholds = (np.ascontiguousarray(np.array(v, np.float64))
                                                      for v in (offsets, extras, thresholds))

    def run(self, part, rho_t: np.ndarray, sampled: bool) -> dict[str, np.ndarray]:
        n, T = part.z.shape
        K, M, L = len(self.offsets), len(self.extras), len(self.thresholds)
        out = {k: np.empty(n) for k in ("samp_max", "samp_low", "z_top", "zhat_top", "d_top")}
        out.update(cont_max=np.empty((K, n)), cont_low=np.empty((K, n)), leader=np.empty(T),
                   bound_norm=np.empty((M, T)), s_max=np.empty(n),
                   s_count=np.zeros(L, np.int64))
        z0 = np.ascontiguousarray(part.z0, np.float64)
        _auditc.block(_rows(part.z), _rows(part.zhat) if sampled else _rows(part.z),
                      _rows(part.s), _rows(rho_t), z0,
                      np.ascontiguousarray(part.zhat0, np.float64) if sampled else z0,
                      self.h, self.b, self.starts, self.cols, self.weights, self.offsets,
                      self.extras, self.thresholds, sampled, tuple(out.values()))
        return out


def add_bounded(audit, part, kernel: BlockKernel) -> None:
    """Audit._add_bounded (its docstring says what and why) from the compiled block."""
    cert, g, counts = audit.cert, audit.sc.graph, audit.counts
    rho0, rho_inf, decay = audit.law
    # signals()' operations, in its order (the same bits)
    rho_t = (rho0 - rho_inf) * np.exp(-decay * part.t[None, :]) + rho_inf
    sampled = part.ehat is None
    k = kernel.run(part, rho_t, sampled)
    if not sampled:
        audit._take("sampled", np.abs(part.ehat) / (rho_t + part.s))
    else:
        zhat_top = k["zhat_top"]
        size = (g.h * k["z_top"] + g.a_abs(zhat_top)
                + g.b * np.abs(part.zhat0).max(initial=0.0))
        if not (np.isfinite(zhat_top).all()
                and audit._settled_rows("sampled", k["samp_max"], size, k["samp_low"])):
            varrho = rho_t + part.s
            hz, bz0 = g.h[:, None] * part.z, g.b[:, None] * part.zhat0[None, :]
            audit._take("sampled", np.abs(hz - g.A @ part.zhat - bz0) / varrho)
    d_top = k["d_top"]
    size = g.h * d_top + g.a_abs(d_top)               # |W| |d|, row by row
    exact = None
    finite = bool(np.isfinite(d_top).all())           # (0 * NaN: any non-finite makes all dense)
    if not (finite and audit._settled_rows("continuous", k["cont_max"][0], size,
                                           k["cont_low"][0])):
        exact = np.abs(g.W @ (part.z - part.z0[None, :]))
        audit._take("continuous", exact / ((rho_t + part.s) + audit.delta))
    leader = k["leader"]
    counts["s_bound"] += int(k["s_count"][0])
    with np.errstate(all="ignore"):                   # sigma_min = 0: no bound (inf)
        counts["leader_bound"] += int((leader > k["bound_norm"][0] / cert.sigma_min).sum())
    audit.max_s = np.maximum(audit.max_s, part.s.max(axis=1))     # numpy's (the docstring)
    audit.acc.add("leader_error", leader)
    audit.leader_final = leader[-1]
    audit.columns += part.t.size
    if audit.network is not None:
        if not (finite and audit._settled_rows("continuous_net", k["cont_max"][1], size,
                                               k["cont_low"][1])):
            exact = np.abs(g.W @ (part.z - part.z0[None, :])) if exact is None else exact
            audit._take("continuous_net", exact / (rho_t + part.s + audit.delta_net))
        counts["s_net"] += int(k["s_count"][1])
        with np.errstate(all="ignore"):
            counts["leader_net"] += int((leader > k["bound_norm"][1] / cert.sigma_min).sum())
