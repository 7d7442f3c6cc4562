"""Measuring the AP table's cells: one function for every role.

A cell is the AP (both conventions, IoU 0.3 / 0.5 / 0.7) and the map-view vehicle IoU, each
with its bootstrap standard error, of the fusion net over a set of scenes in which ``n``
collaborators are fused. The roles differ
only in which collaborators are degraded and where they stand:

* ``baseline``: n clean collaborators at random in-range distances, nothing degraded;
* ``probe``: n collaborators, the first drawn in a distance bin and degraded (budget alpha,
  data age tau), the other n - 1 clean at random distances;
* ``uniform``: all n degraded at the same (alpha, tau), random distances; these cells show
  how harms compound when several collaborators are degraded together.

:func:`measure_group` measures every (alpha, tau) cell of one group on common scenes: the
scenes, the ego's raster and the clean collaborators' rasters are rendered once, each
degraded collaborator is rendered once per data age and coded once at every budget, and
the ground truth's BEV occupancy is rasterised once per scene batch, and
a budget at which every degraded collaborator is dropped (nothing fits) gives the same
fused input at every age, so it is detected once and its flags serve every age.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from scjax.perception import codec, fusion, pipeline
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


@jax.jit
def _fused_input(ego, cols, delivered, ai):
    """The fusion net's input [S, H, W, 5] of one cell, built inside one program.

    ego ``[S, H, W, 2]``; cols: per slot, a clean raster ``[S, H, W, 2]`` or a degraded
    slot's rasters at every budget ``[A, S, H, W, 2]``; delivered: per slot, ``None``
    (clean) or ``[A, S]`` bool; ai: the budget's index (traced, so every budget shares the
    program)."""
    pick = [c if c.ndim == 4 else jax.lax.dynamic_index_in_dim(c, ai, keepdims=False)
            for c in cols]
    masks = [jnp.ones(ego.shape[0], bool) if d is None
             else jax.lax.dynamic_index_in_dim(d, ai, keepdims=False) for d in delivered]
    col = jnp.stack(pick, axis=1) if pick else jnp.zeros((ego.shape[0], 0) + ego.shape[1:],
                                                          ego.dtype)
    mask = jnp.stack(masks, axis=1) if masks else jnp.zeros((ego.shape[0], 0), bool)
    return fusion.pool_inputs(ego, col, mask)


def _max_se(summary: dict) -> float:
    return max(v for k, v in summary.items() if k.endswith("_se"))


def measure_group(key, group: CellGroup, p_fusion, p_codec, alphas, latencies_ms, *,
                  setup: Setup = Setup(), chunk: int = 320, n_boot: int = 100,
                  convention: str = "opencood", se_target: float | None = None,
                  top_up: int = 160, max_scenes: int | None = None) -> list[dict]:
    """Every (latency, alpha) cell of ``group`` (a group without degraded slots has one
    cell, clean, at alpha 1 and age 0).

    Args:
        key: PRNG key of the group (scenes, rasters and sensor noise all derive from it;
            a degraded collaborator keeps its sensor noise across ages, so the cells of a
            group differ only by the degradation).
        group: the cells' scenes and roles; alphas ``[A]`` budgets; latencies_ms ``[L]``.
        chunk: scenes rendered at once; the keys are drawn per chunk, so the result depends
            on it (a build records it in its plan).
        se_target: when set, after the group's ``n_scenes`` the group is topped up by
            ``top_up`` more scenes at a time (the next chunks of the same key stream, so
            the first scenes are unchanged) while any cell's standard error (any AP
            column, either convention, or the BEV IoU) exceeds it, up to ``max_scenes`` (default
            ``2 * n_scenes``). Each row's ``n_scenes`` is the count measured.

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
    acc = {(li, ai): ([], [], [], []) for li in range(n_l) for ai in range(n_a)}
    used_acc = np.zeros((n_l, n_a))
    deliv_acc = np.zeros((n_l, n_a))
    dists = []
    src = {c: set() for c in acc}  # the latency index whose detections each cell used
    k_d, k_s, k_e, k_c = jax.random.split(key, 4)

    def measure_chunk(ci, s):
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
        truth = pipeline.bev_truth(sb.gt_boxes, sb.gt_mask, setup)
        slots = {j: pipeline.render_collaborator(kc[j], sb, j, 0.0, setup) for j in clean_slots}
        dropped_flags = {}  # alpha index -> flags of the input with every degraded slot dropped
        for li, lat in enumerate(latencies_ms):
            coded = {}
            for j in deg:
                r = pipeline.render_collaborator(kc[j], sb, j, lat / 1000.0, setup)
                rec, dl, us = codec.rate_controlled(p_codec, r, alphas, cfg=setup.codec)
                coded[j] = rec, dl, np.asarray(dl), np.asarray(us)
            cols = tuple(coded[j][0] if j in coded else slots[j] for j in range(group.n))
            masks = tuple(coded[j][1] if j in coded else None for j in range(group.n))
            for ai in range(n_a):
                if deg:
                    used_acc[li, ai] += sum(coded[j][3][ai].sum() for j in deg) / len(deg)
                    deliv_acc[li, ai] += sum(coded[j][2][ai].sum() for j in deg) / len(deg)
                none_sent = bool(deg) and not any(coded[j][2][ai].any() for j in deg)
                if none_sent and ai in dropped_flags:
                    res, src_li = dropped_flags[ai]
                    src[li, ai].add(src_li)
                else:
                    x = _fused_input(ego, cols, masks, ai)
                    res = pipeline.detect_pooled(p_fusion, x, sb.gt_boxes, sb.gt_mask,
                                                 setup=setup, truth=truth)
                    if none_sent:
                        dropped_flags[ai] = res, li
                    src[li, ai].add(li)
                for lst, v in zip(acc[li, ai], res, strict=True):
                    lst.append(v)

    def summarise():
        out = {}
        for li in range(n_l):
            for ai in range(n_a):
                tps, scs, ngs, bevs = acc[li, ai]
                (first,) = src[li, ai] if len(src[li, ai]) == 1 else (li,)
                if first != li:  # the very flags of an earlier age: the same AP and resamples
                    out[li, ai] = out[first, ai]
                else:
                    out[li, ai] = pipeline.ap_summary(
                        np.concatenate(tps, 1), np.concatenate(scs), np.concatenate(ngs),
                        n_boot=n_boot, convention=convention)
                    out[li, ai].update(pipeline.bev_summary(np.concatenate(bevs),
                                                            n_boot=n_boot))
        return out

    n_done, ci = 0, 0
    while n_done < group.n_scenes:
        s = min(chunk, group.n_scenes - n_done)
        measure_chunk(ci, s)
        n_done, ci = n_done + s, ci + 1
    summaries = summarise()
    limit = 2 * group.n_scenes if max_scenes is None else max_scenes
    while (se_target is not None and n_done < limit
           and max(_max_se(v) for v in summaries.values()) > se_target):
        s = min(top_up, limit - n_done)
        measure_chunk(ci, s)
        n_done, ci = n_done + s, ci + 1
        summaries = summarise()

    dist = np.concatenate(dists)
    d_mean = float(dist.mean()) if dist.size else float("nan")
    d_lo, d_hi = group.distance_m if group.distance_m is not None else (np.nan, np.nan)
    rows = []
    for li, lat in enumerate(latencies_ms):
        for ai, a in enumerate(alphas):
            ng = np.concatenate(acc[li, ai][2])
            rows.append(dict(
                role=group.role, n_collaborators=group.n, distance_lo_m=d_lo,
                distance_hi_m=d_hi, distance_mean_m=d_mean, alpha=float(a),
                alpha_used=float(used_acc[li, ai] / n_done) if deg else 1.0,
                delivered=float(deliv_acc[li, ai] / n_done) if deg else 1.0,
                latency_ms=float(lat), n_scenes=n_done, n_gt=int(ng.sum()),
                **summaries[li, ai]))
    return rows
