"""Measuring the AP table's cells: one function for every role.

A cell is the AP (both conventions, IoU 0.3 / 0.5 / 0.7, with bootstrap standard errors) of
the fusion net over a set of scenes in which ``n`` collaborators are fused. The roles differ
only in which collaborators are degraded and where they stand:

* ``baseline``: n clean collaborators at random in-range distances, nothing degraded;
* ``probe``: n collaborators, the first drawn in a distance bin and degraded (budget alpha,
  data age tau), the other n - 1 clean at random distances;
* ``uniform``: all n degraded at the same (alpha, tau), random distances; these cells show
  how harms compound when several collaborators are degraded together.

:func:`measure_group` measures every (alpha, tau) cell of one group on common scenes: the
scenes, the ego's raster and the clean collaborators' rasters are rendered once, each
degraded collaborator is rendered once per data age and coded once at every budget, and
a budget at which every degraded collaborator is dropped (nothing fits) gives the same
fused input at every age, so it is detected once and its flags serve every age.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from scjax.perception import codec, pipeline
from scjax.perception.pipeline import Setup

__all__ = ["ROLES", "CellGroup", "measure_group"]

ROLES = ("baseline", "probe", "uniform")


@dataclasses.dataclass(frozen=True)
class CellGroup:
    """One group of cells measured on common scenes.

    Attributes:
        role: one of :data:`ROLES`.
        n: collaborators fused (0..4).
        n_scenes: scenes of every cell of the group.
        distance_m: ``(lo, hi)`` bin of the first collaborator's distance (probe), metres;
            ``None``: every collaborator at a random in-range distance.
        degraded: slots sent through the codec at a budget and aged; the others are clean.
    """

    role: str
    n: int
    n_scenes: int
    distance_m: tuple[float, float] | None = None
    degraded: tuple[int, ...] = ()

    def __post_init__(self):
        if self.role not in ROLES:
            raise ValueError(f"role must be one of {ROLES}, got {self.role!r}")
        if any(not 0 <= j < self.n for j in self.degraded):
            raise ValueError(f"degraded slots {self.degraded} outside 0..{self.n - 1}")

    @classmethod
    def baseline(cls, n, n_scenes):
        return cls("baseline", n, n_scenes)

    @classmethod
    def probe(cls, n, n_scenes, d_lo, d_hi):
        return cls("probe", n, n_scenes, (float(d_lo), float(d_hi)), (0,))

    @classmethod
    def uniform(cls, n, n_scenes):
        return cls("uniform", n, n_scenes, None, tuple(range(n)))


def measure_group(key, group: CellGroup, p_fusion, p_codec, alphas, latencies_ms, *,
                  setup: Setup = Setup(), chunk: int = 320, n_boot: int = 100,
                  convention: str = "opencood") -> list[dict]:
    """Every (latency, alpha) cell of ``group`` (a group without degraded slots has one
    cell, clean, at alpha 1 and age 0).

    Args:
        key: PRNG key of the group (scenes, rasters and sensor noise all derive from it;
            a degraded collaborator keeps its sensor noise across ages, so the cells of a
            group differ only by the degradation).
        group: the cells' scenes and roles; alphas ``[A]`` budgets; latencies_ms ``[L]``.
        chunk: scenes rendered at once; the keys are drawn per chunk, so the result depends
            on it (a build records it in its plan).

    Returns:
        rows (dicts) in latency-major, then alpha order, with the table's columns.
    """
    deg = group.degraded
    clean_slots = [j for j in range(group.n) if j not in deg]
    if not deg:
        alphas, latencies_ms = np.array([1.0]), np.array([0.0])
    alphas = np.asarray(alphas, float)
    latencies_ms = np.asarray(latencies_ms, float)
    n_a, n_l = len(alphas), len(latencies_ms)
    acc = {(li, ai): ([], [], []) for li in range(n_l) for ai in range(n_a)}
    used_acc = np.zeros((n_l, n_a))
    deliv_acc = np.zeros((n_l, n_a))
    dists = []
    src = {c: set() for c in acc}  # the latency index whose detections each cell used
    k_d, k_s, k_e, k_c = jax.random.split(key, 4)
    for ci, i in enumerate(range(0, group.n_scenes, chunk)):
        s = min(chunk, group.n_scenes - i)
        kd, ks, ke = (jax.random.fold_in(k, ci) for k in (k_d, k_s, k_e))
        kc = jax.random.split(jax.random.fold_in(k_c, ci), max(group.n, 1))
        tgt = np.full((s, group.n), np.nan)
        if group.distance_m is not None:
            lo, hi = group.distance_m
            tgt[:, 0] = np.asarray(jax.random.uniform(kd, (s,), minval=lo, maxval=hi))
        sb = pipeline.draw_scenes(ks, s, tgt, setup=setup, sort=group.distance_m is None)
        d = sb.collab_distance_m
        dists.append(d[:, list(deg)] if deg else d)
        ego = pipeline.render_ego(ke, sb, setup)
        slots = {j: pipeline.render_collaborator(kc[j], sb, j, 0.0, setup) for j in clean_slots}
        dropped_flags = {}  # alpha index -> flags of the input with every degraded slot dropped
        for li, lat in enumerate(latencies_ms):
            coded = {}
            for j in deg:
                r = pipeline.render_collaborator(kc[j], sb, j, lat / 1000.0, setup)
                coded[j] = codec.rate_controlled(p_codec, r, alphas, cfg=setup.codec)
            for ai in range(n_a):
                delivered = {j: np.asarray(coded[j][1][ai]) for j in deg}
                used = {j: np.asarray(coded[j][2][ai]) for j in deg}
                if deg:
                    used_acc[li, ai] += sum(u.sum() for u in used.values()) / len(deg)
                    deliv_acc[li, ai] += sum(v.sum() for v in delivered.values()) / len(deg)
                none_sent = bool(deg) and not any(v.any() for v in delivered.values())
                if none_sent and ai in dropped_flags:
                    res, src_li = dropped_flags[ai]
                    src[li, ai].add(src_li)
                else:
                    cols, masks = [], []
                    for j in range(group.n):
                        if j in coded:
                            cols.append(coded[j][0][ai])
                            masks.append(jnp.asarray(delivered[j]))
                        else:
                            cols.append(slots[j])
                            masks.append(jnp.ones(s, bool))
                    col = (jnp.stack(cols, axis=1) if cols
                           else jnp.zeros((s, 0) + ego.shape[1:], ego.dtype))
                    mask = jnp.stack(masks, axis=1) if masks else jnp.zeros((s, 0), bool)
                    res = pipeline.detect_and_match(p_fusion, ego, col, mask, sb.gt_boxes,
                                                    sb.gt_mask, setup=setup)
                    if none_sent:
                        dropped_flags[ai] = res, li
                    src[li, ai].add(li)
                for lst, v in zip(acc[li, ai], res, strict=True):
                    lst.append(v)
    dist = np.concatenate(dists)
    d_mean = float(dist.mean()) if dist.size else float("nan")
    d_lo, d_hi = group.distance_m if group.distance_m is not None else (np.nan, np.nan)
    rows, summaries = [], {}
    for li, lat in enumerate(latencies_ms):
        for ai, a in enumerate(alphas):
            tps, scs, ngs = acc[li, ai]
            tp, sc, ng = np.concatenate(tps, 1), np.concatenate(scs), np.concatenate(ngs)
            (first,) = src[li, ai] if len(src[li, ai]) == 1 else (li,)
            if first != li:  # the very flags of an earlier age: the same AP and resamples
                summ = summaries[first, ai]
            else:
                summ = pipeline.ap_summary(tp, sc, ng, n_boot=n_boot, convention=convention)
            summaries[li, ai] = summ
            rows.append(dict(
                role=group.role, n_collaborators=group.n, distance_lo_m=d_lo,
                distance_hi_m=d_hi, distance_mean_m=d_mean, alpha=float(a),
                alpha_used=float(used_acc[li, ai] / group.n_scenes) if deg else 1.0,
                delivered=float(deliv_acc[li, ai] / group.n_scenes) if deg else 1.0,
                latency_ms=float(lat), n_scenes=group.n_scenes, n_gt=int(ng.sum()), **summ))
    return rows
