"""Small synthetic AP tables whose cells follow closed forms, and hand-written references of
the join rules on them (shared by the ``test_ap_table*.py`` files)."""

from __future__ import annotations

import numpy as np
import pandas as pd

D_EDGES = np.array([0.0, 20.0, 40.0, 70.0])
CENTRES = 0.5 * (D_EDGES[:-1] + D_EDGES[1:])
ALPHAS = np.array([0.0, 0.1, 0.4, 1.0])
LATS = np.array([0.0, 100.0, 500.0])
CAP = 0.25  # harm cap the synthetic uniform cells are made with (AP@0.5)

PROV = dict(join_rule="mitigated_count", join_mae=0.0, seed=0, model_sha256="x", n_scenes=1,
            code_version="test", date="2026-01-01")


def probe_fn(n, d, a, t):
    """A multilinear function of (d, a, t) per n: interpolation must reproduce it exactly."""
    return 0.38 + 0.05 * n + 0.1 * a - 0.0001 * t - 0.001 * d + 0.0001 * a * d - 0.00005 * a * t


def base_fn(n):
    return 0.4 + 0.06 * n


def cell_frame(shift70: float = 0.1) -> pd.DataFrame:
    """Baseline rows n = 0..4 and probe rows n = 1..4 on the grids above; AP@0.7 is AP@0.5
    minus ``shift70``."""
    rows = [dict(role="baseline", n_collaborators=n, distance_lo_m=np.nan, distance_hi_m=np.nan,
                 alpha=1.0, alpha_used=1.0, latency_ms=0.0, ap50=base_fn(n),
                 ap70=base_fn(n) - shift70, ap50_se=0.01, ap70_se=0.01) for n in range(5)]
    for n in range(1, 5):
        for lo, hi in zip(D_EDGES[:-1], D_EDGES[1:], strict=True):
            c = 0.5 * (lo + hi)
            for a in ALPHAS:
                for t in LATS:
                    v = probe_fn(n, c, a, t)
                    rows.append(dict(role="probe", n_collaborators=n, distance_lo_m=lo,
                                     distance_hi_m=hi, alpha=a, alpha_used=0.8 * a if a < 1 else a,
                                     latency_ms=t, ap50=v, ap70=v - shift70, ap50_se=0.01,
                                     ap70_se=0.01))
    return pd.DataFrame(rows)


def count_ref(ap, cap=CAP):
    """Independent inverse of the synthetic baseline curve B(c) = 0.4 + 0.06 c (c >= 0),
    B(c) = 0.4 - cap (1 - exp(0.06 c / cap)) below 0."""
    if ap >= 0.4:
        return (ap - 0.4) / 0.06
    return cap / 0.06 * np.log(1.0 - (0.4 - ap) / cap)


def ap_ref(c, cap=CAP):
    return 0.4 + 0.06 * c if c >= 0 else 0.4 - cap * (1.0 - np.exp(0.06 * c / cap))


def worth_ref(n_row, d, a, t, cap=CAP):
    """Worth of one collaborator read on (fractional) probe row n_row, by hand."""
    lo = min(int(np.floor(n_row)), 3)
    f = n_row - lo

    def w(r):
        return count_ref(probe_fn(r, d, a, t), cap) - (r - 1)

    return (1 - f) * w(lo) + f * w(lo + 1)


def mitigated_uniform_ref(n, a, t, cap=CAP):
    """The mitigated-count rule's mean field for n collaborators all at (a, t)."""
    help_ = np.mean([max(0.0, count_ref(probe_fn(n, c, a, t), cap) - (n - 1)) for c in CENTRES])
    row = min(max(1.0 + (n - 1) * help_, 1.0), 4.0)
    return ap_ref(n * np.mean([worth_ref(row, c, a, t, cap) for c in CENTRES]), cap)


def mitigated_frame(cap=CAP, shift70: float = 0.1) -> pd.DataFrame:
    """:func:`cell_frame` plus uniform cells n = 2..4 that follow the mitigated-count rule's
    mean field with harm cap ``cap`` (AP@0.5; AP@0.7 shifted like the other cells)."""
    rows = [dict(role="uniform", n_collaborators=n, distance_lo_m=np.nan, distance_hi_m=np.nan,
                 alpha=a, alpha_used=0.8 * a if a < 1 else a, latency_ms=t,
                 ap50=mitigated_uniform_ref(n, a, t, cap),
                 ap70=mitigated_uniform_ref(n, a, t, cap) - shift70, ap50_se=0.01, ap70_se=0.01)
            for n in range(2, 5) for a in ALPHAS for t in LATS]
    return pd.concat([cell_frame(shift70), pd.DataFrame(rows)], ignore_index=True)


def mixed_queries(seed, g, k, *, p_fused, p_dropped):
    """Random mixed-quality queries on the synthetic table: fused, distance (between the
    outer bin centres), alpha (0 with probability p_dropped), latency; each [g, k]."""
    rng = np.random.default_rng(seed)
    fused = rng.uniform(size=(g, k)) < p_fused
    dist = rng.uniform(CENTRES[0], CENTRES[-1], (g, k))
    alpha = np.where(rng.uniform(size=(g, k)) < p_dropped, 0.0, rng.uniform(0, 1, (g, k)))
    return fused, dist, alpha, rng.uniform(0, 500, (g, k))
