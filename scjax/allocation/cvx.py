"""Reference convex programs of the allocation rules (cvxpy, solved by Clarabel).

Every program is written per geometry over its ``n`` transmitting collaborators, in units
of the total bandwidth W (shares ``beta = b / W``, spectral SNR ``sigma = s / W``) so that
Clarabel sees numbers of order one. The rate ``beta ln(1 + sigma / beta)`` is the concave
``-rel_entr(beta, beta + sigma)`` (docs/design.md, "Allocation", convex formulation);
weights and SNRs are ``cp.Parameter``s and the weighted objective goes through an
epigraph variable ``t <= -rel_entr(...)``, which keeps the program DPP. Each program is
built once per ``(kind, n)``, checked with ``is_dcp(dpp=True)``, cached, and re-solved
by setting the parameters' values.

Programs (``beta``, ``q`` variables; the rest parameters):

* ``weighted``: max ``w @ t`` s.t. ``t <= -rel_entr(beta, beta + sigma)``, ``sum beta <= 1``.
* ``maxmin``: max ``r`` s.t. ``r <= -rel_entr(beta, beta + sigma)``, ``sum beta <= 1``.
* ``weighted_joint`` / ``maxmin_joint``: the same with ``sigma`` replaced by ``a * q``, the
  power ``q`` (fraction of the power budget) a variable too: ``sum q <= 1``,
  ``0 <= q <= cap``. ``b log(1 + g p / (rho b))`` is the perspective of a concave function
  of ``p``, hence jointly concave; ``a * q`` is a parameter times a variable, so DPP.
* ``minbw_maxmin``: min ``sum beta`` s.t. ``-rel_entr(beta, beta + sigma) >= 1`` (shares in
  units of the target rate: the least bandwidth at which every link reaches it).
* ``minbw_proportional``: min ``x`` s.t. ``-rel_entr(x, x + S) >= S / min_k s_k`` (TWD's
  proportional split ``b_k = x s_k / S`` at its least total: the weakest link reaches 1).

Threads: a program is one cvxpy problem whose parameters are set and then solved (and
Clarabel's solver object is reused between solves), so one thread at a time uses it: each
program holds a lock over setting, solving and reading back (without it the sweep's two
worker threads, ``solver=cvxpy joint_power=true``, failed in Clarabel with "Already
mutably borrowed", and one thread's solve could read another's parameters).

A status other than optimal raises :class:`~scjax.errors.SolverError` (or
:class:`~scjax.errors.InfeasibleError`) naming the geometry index and the status.
"""

from __future__ import annotations

import threading
import warnings

import cvxpy as cp
import numpy as np

from scjax.errors import InfeasibleError, SolverError

__all__ = ["CLARABEL_SETTINGS", "joint_shares", "maxmin_shares", "minbw_maxmin",
           "minbw_proportional", "program", "weighted_shares"]

#: Clarabel settings of the reference solves (tighter than its 1e-8 defaults so that the
#: allocations, not just the objective, are resolved to ~1e-6 of W).
CLARABEL_SETTINGS = {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10}
_ACCEPTED = (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)
_INFEASIBLE = (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE, cp.UNBOUNDED, cp.UNBOUNDED_INACCURATE)

_CACHE: dict = {}
_CACHE_LOCK = threading.Lock()


class _Program:
    """A DPP problem with named parameters and the variables to read back."""

    def __init__(self, problem: cp.Problem, params: dict, out: dict):
        if not problem.is_dcp(dpp=True):
            raise SolverError("allocation program is not DPP (internal error)")
        self.problem = problem
        self.params = params
        self.out = out
        self.lock = threading.Lock()  # one solve at a time (the module docstring)

    def solve(self, geometry_index: int, kind: str, **values):
        with self.lock:
            return self._solve(geometry_index, kind, values)

    def _solve(self, geometry_index: int, kind: str, values: dict):
        for name, value in values.items():
            self.params[name].value = value
        try:
            with warnings.catch_warnings():
                # an OPTIMAL_INACCURATE solve warns; its status is checked just below
                warnings.simplefilter("ignore", UserWarning)
                self.problem.solve(solver=cp.CLARABEL, **CLARABEL_SETTINGS)
        except cp.SolverError as exc:
            raise SolverError(
                f"Clarabel failed on geometry {geometry_index} ({kind}): {exc}",
                geometry_index=geometry_index, status="solver_error",
            ) from exc
        status = self.problem.status
        if status in _INFEASIBLE:
            raise InfeasibleError(
                f"{kind} program is {status} for geometry {geometry_index}",
                geometry_index=geometry_index, status=status,
            )
        if status not in _ACCEPTED or any(v.value is None for v in self.out.values()):
            raise SolverError(
                f"Clarabel returned status {status!r} for geometry {geometry_index} ({kind})",
                geometry_index=geometry_index, status=status,
            )
        return {name: np.asarray(v.value, float) for name, v in self.out.items()}


def _build(kind: str, n: int) -> _Program:
    beta = cp.Variable(n, nonneg=True)
    if kind in ("weighted", "maxmin", "weighted_joint", "maxmin_joint"):
        joint = kind.endswith("_joint")
        params = {}
        if joint:
            a = cp.Parameter(n, nonneg=True)
            cap = cp.Parameter(n, nonneg=True)
            q = cp.Variable(n, nonneg=True)
            rate = -cp.rel_entr(beta, beta + cp.multiply(a, q))
            cons = [cp.sum(beta) <= 1, cp.sum(q) <= 1, q <= cap]
            params.update(a=a, cap=cap)
            out = {"beta": beta, "q": q}
        else:
            sigma = cp.Parameter(n, nonneg=True)
            rate = -cp.rel_entr(beta, beta + sigma)
            cons = [cp.sum(beta) <= 1]
            params.update(sigma=sigma)
            out = {"beta": beta}
        if kind.startswith("weighted"):
            w = cp.Parameter(n, nonneg=True)
            t = cp.Variable(n)
            params.update(w=w)
            problem = cp.Problem(cp.Maximize(w @ t), [t <= rate, *cons])
        else:
            r = cp.Variable()
            problem = cp.Problem(cp.Maximize(r), [r <= rate, *cons])
        return _Program(problem, params, out)
    if kind == "minbw_maxmin":
        sigma = cp.Parameter(n, nonneg=True)
        problem = cp.Problem(cp.Minimize(cp.sum(beta)), [-cp.rel_entr(beta, beta + sigma) >= 1])
        return _Program(problem, {"sigma": sigma}, {"beta": beta})
    if kind == "minbw_proportional":
        x = cp.Variable(nonneg=True)
        inv_c = cp.Parameter(nonneg=True)
        total = cp.Parameter(nonneg=True)
        problem = cp.Problem(cp.Minimize(x), [-cp.rel_entr(x, x + total) >= inv_c])
        return _Program(problem, {"inv_c": inv_c, "total": total}, {"x": x})
    raise ValueError(kind)


def program(kind: str, n: int) -> _Program:
    """The cached program ``kind`` over ``n`` links (built on first use)."""
    key = (kind, n)
    with _CACHE_LOCK:
        if key not in _CACHE:
            _CACHE[key] = _build(kind, n)
        return _CACHE[key]


def _clean_shares(beta):
    beta = np.maximum(beta, 0.0)
    total = beta.sum()
    return beta / total if total > 1.0 else beta


def weighted_shares(sigma, weights, active):
    """Weighted sum-rate shares ``[G, K]`` (fractions of W); inactive links get 0."""
    out = np.zeros_like(sigma)
    for g in range(sigma.shape[0]):
        idx = np.flatnonzero(active[g] & (sigma[g] > 0) & (weights[g] > 0))
        if idx.size == 0:
            continue
        w = weights[g, idx]
        res = program("weighted", idx.size).solve(
            g, "weighted sum-rate", sigma=sigma[g, idx], w=w / w.max()
        )
        out[g, idx] = _clean_shares(res["beta"])
    return out


def maxmin_shares(sigma, active):
    """Max-min (equal-rate) shares ``[G, K]``; inactive links get 0."""
    out = np.zeros_like(sigma)
    for g in range(sigma.shape[0]):
        idx = np.flatnonzero(active[g] & (sigma[g] > 0))
        if idx.size == 0:
            continue
        res = program("maxmin", idx.size).solve(g, "max-min rate", sigma=sigma[g, idx])
        out[g, idx] = _clean_shares(res["beta"])
    return out


def joint_shares(a, weights, active, cap, *, maxmin: bool):
    """Joint bandwidth and power: ``(beta, q)`` each ``[G, K]``.

    ``a`` the spectral SNR over W at the whole power budget, ``cap`` each link's power cap
    as a fraction of the budget, ``weights`` ignored when ``maxmin``.
    """
    beta_out = np.zeros_like(a)
    q_out = np.zeros_like(a)
    kind = "maxmin_joint" if maxmin else "weighted_joint"
    for g in range(a.shape[0]):
        ok = active[g] & (a[g] > 0) & (cap[g] > 0)
        if not maxmin:
            ok &= weights[g] > 0
        idx = np.flatnonzero(ok)
        if idx.size == 0:
            continue
        values = {"a": a[g, idx], "cap": np.minimum(cap[g, idx], 1.0)}
        if not maxmin:
            w = weights[g, idx]
            values["w"] = w / w.max()
        res = program(kind, idx.size).solve(g, kind.replace("_", " "), **values)
        beta_out[g, idx] = _clean_shares(res["beta"])
        q = np.clip(res["q"], 0.0, values["cap"])
        q_out[g, idx] = q / q.sum() if q.sum() > 1.0 else q
    return beta_out, q_out


def minbw_maxmin(sigma_r, active):
    """Least total bandwidth (units of the target rate) at which every active link of
    spectral SNR ``sigma_r`` (same units) reaches rate 1: ``[G]``."""
    out = np.zeros(sigma_r.shape[0])
    for g in range(sigma_r.shape[0]):
        idx = np.flatnonzero(active[g])
        if idx.size == 0:
            continue
        res = program("minbw_maxmin", idx.size).solve(
            g, "minimum bandwidth (equal rate)", sigma=sigma_r[g, idx]
        )
        out[g] = res["beta"].sum()
    return out


def minbw_proportional(sigma_r, active):
    """Least total of TWD's proportional split at which every active link reaches rate 1
    (units of the target rate): ``[G]``."""
    out = np.zeros(sigma_r.shape[0])
    for g in range(sigma_r.shape[0]):
        s = sigma_r[g, active[g]]
        if s.size == 0:
            continue
        total = s.sum()
        res = program("minbw_proportional", 1).solve(
            g, "minimum bandwidth (proportional)", inv_c=total / s.min(), total=total
        )
        out[g] = float(res["x"])
    return out
