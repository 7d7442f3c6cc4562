"""Detection evaluator: AP at BEV IoU thresholds exactly as OpenCOOD computes it, and the
map-view vehicle IoU CoBEVT reports.

OpenCOOD (``opencood/utils/eval_utils.py``, ``caluclate_tp_fp`` / ``calculate_ap`` /
``voc_ap``): in every frame the detections are taken in descending score order and each,
in turn, is a true positive when its best IoU with a ground-truth box not yet matched in
that frame reaches the threshold (that box is then used up; among equal IoUs the first box
wins), otherwise a false positive. The flags of all frames are then put in one list, the
cumulative TP / FP counts give recall ``tp / n_gt`` and precision ``tp / (tp + fp)`` at
every detection, recall is padded with 0 in front and 1 at the end, precision with 0 at
both ends, the precision is replaced by its running maximum from the right (the envelope)
and AP is the sum of ``(r_i - r_{i-1}) * p_i`` over the points where recall changes (VOC
2010 all-point interpolation). Boxes are BEV rotated rectangles (x, y, length, width, yaw)
and the IoU is the exact polygon IoU for any yaw.

Two conventions for the order of that list (``convention=``):

* ``"opencood"`` (OpenCOOD's default, written to ``eval.yaml`` and the one the OPV2V
  literature reports): each frame's flags in that frame's score order, the frames
  concatenated in frame order. Scores are never compared across frames, so the curve
  depends on the order of the frames: a confident false positive in a late frame lowers
  only the precision after it, and a frame of many low-score false positives drags the
  precision down for every later frame's true positives.
* ``"global"`` (``--global_sort_detections``, ``eval_global_sort.yaml``): all frames'
  detections sorted by score together, the textbook VOC / KITTI curve, independent of the
  frame order. The two agree when every frame holds one detection or the scores are
  ordered alike in every frame; on detections whose per-frame scores are uncalibrated
  across frames they differ by tens of AP points (``tests/test_perception_eval.py``).

Ties in score keep the input order (a stable sort); OpenCOOD's ``np.argsort`` with the
default quicksort leaves tied scores in an order of the sort's own choosing. An empty set
of ground truth gives AP 0 (OpenCOOD divides by zero).

Routines: :func:`average_precision` (the NumPy reference, one frame at a time, with
:func:`rotated_iou` by convex-polygon clipping), and the batched JAX path the table build
uses: :func:`rotated_iou_jax` (Green's theorem over the clipped edges of both boxes, a
second exact method), :func:`match_frames` (the greedy matching of many frames at once) and
:func:`ap_and_se` (AP in both conventions with bootstrap standard errors).

Map-view vehicle IoU (CoBEVT's metric on OPV2V's camera track, the "dynamic objects" IoU of
its ``inference_camera.py``): here the fused detections are rasterised as boxes
(:func:`bev_occupancy`, on CoBEVT's 256 x 256 grid over the +-50 m window, :class:`BevGrid`)
against the ground-truth boxes rasterised the same way, per frame; :func:`bev_iou_and_se`
averages the frames' IoUs as CoBEVT does and gives the bootstrap standard error.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["IOU_THRESHOLDS", "CONVENTIONS", "box_corners", "rotated_iou", "rotated_iou_jax",
           "average_precision", "frame_flags", "voc_ap", "voc_ap_from_flags", "match_frames",
           "ap_and_se", "bev_iou", "rasterize_boxes", "BEV_RESOLUTION_M", "BevGrid",
           "bev_occupancy", "bev_overlap_counts", "bev_iou_and_se"]

IOU_THRESHOLDS = (0.3, 0.5, 0.7)
#: AP conventions (see the module docstring); the first is the default.
CONVENTIONS = ("opencood", "global")


def box_corners(boxes):
    """Corners [..., 4, 2] (counter-clockwise) of boxes [..., 5] (x, y, l, w, yaw)."""
    return _corners(np.asarray(boxes, float), np)


def _corners(b, xp):
    """Corners of boxes ``b`` [..., 5] with the array module ``xp`` (NumPy or jax.numpy)."""
    c, s = xp.cos(b[..., 4]), xp.sin(b[..., 4])
    hl, hw = 0.5 * b[..., 2], 0.5 * b[..., 3]
    lx = xp.stack([hl, -hl, -hl, hl], axis=-1)
    ly = xp.stack([hw, hw, -hw, -hw], axis=-1)
    x = b[..., 0, None] + c[..., None] * lx - s[..., None] * ly
    y = b[..., 1, None] + s[..., None] * lx + c[..., None] * ly
    return xp.stack([x, y], axis=-1)


def _poly_area(px, py, n):
    """Shoelace area of padded polygons px, py [..., M] with n [...] valid vertices."""
    m = px.shape[-1]
    idx = np.arange(m)
    nxt = np.where(idx[None] + 1 < n[..., None], idx[None] + 1, 0)
    nxt = np.broadcast_to(nxt, px.shape)
    valid = idx[None] < n[..., None]
    x2 = np.take_along_axis(px, nxt, -1)
    y2 = np.take_along_axis(py, nxt, -1)
    return 0.5 * np.abs(np.sum(np.where(valid, px * y2 - x2 * py, 0.0), axis=-1))


def _clip_intersection_area(sub, clip):
    """Area of the intersection of convex quads sub [P, 4, 2] and clip [P, 4, 2] (CCW)."""
    p = sub.shape[0]
    m = 16
    px = np.zeros((p, m))
    py = np.zeros((p, m))
    px[:, :4], py[:, :4] = sub[..., 0], sub[..., 1]
    n = np.full(p, 4)
    for e in range(4):
        ax, ay = clip[:, e, 0], clip[:, e, 1]
        bx, by = clip[:, (e + 1) % 4, 0], clip[:, (e + 1) % 4, 1]

        def side(x, y, ax=ax, ay=ay, bx=bx, by=by):
            return (bx - ax)[:, None] * (y - ay[:, None]) - (by - ay)[:, None] * (x - ax[:, None])

        idx = np.arange(m)
        valid = idx[None] < n[:, None]
        nxt = np.where(idx[None] + 1 < n[:, None], idx[None] + 1, 0)
        qx, qy = np.take_along_axis(px, nxt, 1), np.take_along_axis(py, nxt, 1)
        s_cur, s_nxt = side(px, py), side(qx, qy)
        inside_cur, inside_nxt = s_cur >= 0, s_nxt >= 0
        denom = np.where(np.abs(s_cur - s_nxt) < 1e-12, 1e-12, s_cur - s_nxt)
        t = s_cur / denom
        ix, iy = px + t * (qx - px), py + t * (qy - py)
        # Each edge emits up to two vertices: [current if inside] + [intersection if crossing].
        emit_a = valid & inside_cur
        emit_b = valid & (inside_cur != inside_nxt)
        out_x = np.stack([px, ix], axis=-1).reshape(p, 2 * m)
        out_y = np.stack([py, iy], axis=-1).reshape(p, 2 * m)
        keep = np.stack([emit_a, emit_b], axis=-1).reshape(p, 2 * m)
        order = np.argsort(~keep, axis=1, kind="stable")[:, :m]
        px = np.take_along_axis(out_x, order, 1)
        py = np.take_along_axis(out_y, order, 1)
        n = np.minimum(keep.sum(axis=1), m)
    return _poly_area(px, py, n)


def rotated_iou(a, b):
    """IoU matrix [N, M] of rotated BEV boxes a [N, 5] and b [M, 5] (any yaw), NumPy."""
    a = np.asarray(a, float).reshape(-1, 5)
    b = np.asarray(b, float).reshape(-1, 5)
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    ca, cb = box_corners(a), box_corners(b)
    sub = np.repeat(ca, len(b), axis=0)
    clip = np.tile(cb, (len(a), 1, 1))
    inter = _clip_intersection_area(sub, clip).reshape(len(a), len(b))
    area_a = a[:, 2] * a[:, 3]
    area_b = b[:, 2] * b[:, 3]
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)


def _corners_jax(b):
    """Corners [..., 4, 2] (counter-clockwise) of boxes [..., 5], JAX."""
    return _corners(b, jnp)


#: Distance (m) below which an edge counts as lying on the other box's edge line.
_COLLINEAR_TOL_M = 1e-4


def _clipped_edge_integral(p, q, keep_collinear_same_dir: bool):
    """Sum over the edges of quad p of 1/2 (x dy - y dx) along their parts inside quad q.

    p, q ``[..., 4, 2]`` counter-clockwise, in coordinates near the origin. Each edge
    ``p_i -> p_{i+1}`` is clipped to the four half-planes of q (Cyrus-Beck). An edge lying
    on one of q's edge lines is kept whole when ``keep_collinear_same_dir`` and both run
    the same way, else dropped, so that a boundary shared by the two boxes is counted once
    and a boundary where they only touch from outside not at all.
    """
    p0 = p[..., :, None, :]  # [..., 4 (edge of p), 1, 2]
    p1 = jnp.roll(p, -1, axis=-2)[..., :, None, :]
    q0 = q[..., None, :, :]  # [..., 1, 4 (edge of q), 2]
    eq = jnp.roll(q, -1, axis=-2)[..., None, :, :] - q0
    len_q = jnp.maximum(jnp.linalg.norm(eq, axis=-1), 1e-12)

    def cross(e, r):
        return e[..., 0] * r[..., 1] - e[..., 1] * r[..., 0]

    d0 = cross(eq, p0 - q0) / len_q  # signed distance, > 0 inside q's half-plane
    d1 = cross(eq, p1 - q0) / len_q
    collinear = (jnp.abs(d0) <= _COLLINEAR_TOL_M) & (jnp.abs(d1) <= _COLLINEAR_TOL_M)
    same_dir = jnp.sum(eq * (p1 - p0), axis=-1) > 0
    keep_col = (same_dir if keep_collinear_same_dir else jnp.zeros_like(same_dir))
    denom = jnp.where(jnp.abs(d0 - d1) > 0, d0 - d1, 1.0)
    t = d0 / denom
    lo = jnp.where((d0 < 0) & (d1 >= 0), t, 0.0)  # entering
    hi = jnp.where((d0 >= 0) & (d1 < 0), t, 1.0)  # leaving
    out = (d0 < 0) & (d1 < 0)
    lo = jnp.where(collinear, 0.0, lo)
    hi = jnp.where(collinear, 1.0, hi)
    out = jnp.where(collinear, ~keep_col, out)
    t_lo = jnp.max(jnp.where(out, 2.0, lo), axis=-1)  # [..., 4]
    t_hi = jnp.min(jnp.where(out, -1.0, hi), axis=-1)
    a, b = p[..., :, :], jnp.roll(p, -1, axis=-2)
    s0 = a + t_lo[..., None] * (b - a)
    s1 = a + t_hi[..., None] * (b - a)
    contrib = 0.5 * cross(s0, s1)
    return jnp.sum(jnp.where(t_hi > t_lo, contrib, 0.0), axis=-1)


def rotated_iou_jax(a, b):
    """IoU of rotated BEV boxes a ``[..., 5]`` and b ``[..., 5]`` (broadcast), any yaw, JAX.

    The intersection of two convex polygons is bounded by the parts of each one's edges
    that lie inside the other, so by Green's theorem its area is the sum of
    ``1/2 (x dy - y dx)`` over those clipped edges: a fixed-size computation (8 edges x 4
    half-planes) with no vertex lists, exact up to rounding and independent of
    :func:`rotated_iou` (polygon clipping).
    """
    a = jnp.asarray(a)
    b = jnp.asarray(b)
    origin = a[..., None, :2]
    ca = _corners_jax(a) - origin
    cb = _corners_jax(b) - origin
    inter = _clipped_edge_integral(ca, cb, True) + _clipped_edge_integral(cb, ca, False)
    area_a, area_b = a[..., 2] * a[..., 3], b[..., 2] * b[..., 3]
    inter = jnp.clip(inter, 0.0, jnp.minimum(area_a, area_b))
    union = area_a + area_b - inter
    return jnp.where(union > 0, inter / jnp.maximum(union, 1e-12), 0.0)


@functools.partial(jax.jit, static_argnames=("n_candidates",))
def match_frames(det_boxes, det_scores, gt_boxes, gt_mask, thresholds=IOU_THRESHOLDS, *,
                 n_candidates: int = 8):
    """OpenCOOD's per-frame greedy matching (rotated IoU), batched over frames and thresholds.

    Args:
        det_boxes: ``[F, D, 5]``; det_scores ``[F, D]`` (0 = padding); gt_boxes ``[F, G, 5]``;
            gt_mask ``[F, G]``; thresholds: IoU thresholds ``[T]``.
        n_candidates: ground-truth boxes per detection whose IoU is computed, the nearest by
            centre distance. Two boxes overlap only when their centres are closer than the
            sum of their half-diagonals, so the result is exact whenever no detection has
            more than ``n_candidates`` boxes that close; ``exact`` says whether that held.

    Returns:
        (tp ``[T, F, D]`` bool, false for padding, detections in their input order;
        exact: bool scalar).
    """
    thresholds = jnp.asarray(thresholds, jnp.float32)
    f, d, g = gt_boxes.shape[0], det_boxes.shape[1], gt_boxes.shape[1]
    k = min(n_candidates, g)
    dist = jnp.linalg.norm(det_boxes[:, :, None, :2] - gt_boxes[:, None, :, :2], axis=-1)
    dist = jnp.where(gt_mask[:, None, :], dist, jnp.inf)  # [F, D, G]
    neg, idx = jax.lax.top_k(-dist, min(k + 1, g))
    reach = (0.5 * jnp.hypot(det_boxes[..., 2], det_boxes[..., 3])
             + jnp.max(jnp.where(gt_mask, 0.5 * jnp.hypot(gt_boxes[..., 2], gt_boxes[..., 3]),
                                 0.0), axis=1)[:, None])  # [F, D]
    if k < g:
        exact = jnp.all((det_scores <= 0) | (-neg[..., k] >= reach))
    else:
        exact = jnp.array(True)
    idx = jnp.sort(idx[..., :k], axis=-1)  # ascending: among equal IoUs the first box wins
    cand = jnp.take_along_axis(gt_boxes[:, None, :, :], idx[..., None], axis=2)  # [F, D, K, 5]
    ok = jnp.take_along_axis(jnp.broadcast_to(gt_mask[:, None, :], dist.shape), idx, axis=2)
    iou = jnp.where(ok, rotated_iou_jax(det_boxes[:, :, None, :], cand), -1.0)  # [F, D, K]

    order = jnp.argsort(-det_scores, axis=1, stable=True)
    iou_s = jnp.take_along_axis(iou, order[..., None], axis=1)
    idx_s = jnp.take_along_axis(idx, order[..., None], axis=1)
    valid_s = jnp.take_along_axis(det_scores, order, axis=1) > 0
    inv = jnp.argsort(order, axis=1)

    def per_thr(thr):
        def step(free, inp):
            row, gi, live = inp  # [F, K], [F, K], [F]
            cand_iou = jnp.where(jnp.take_along_axis(free, gi, axis=1), row, -1.0)
            best = jnp.argmax(cand_iou, axis=1)
            hit = live & (jnp.max(cand_iou, axis=1) >= thr)
            used = jnp.take_along_axis(gi, best[:, None], axis=1)[:, 0]
            free = free & ~(hit[:, None] & (jnp.arange(g)[None] == used[:, None]))
            return free, hit

        _, hits = jax.lax.scan(step, gt_mask, (jnp.swapaxes(iou_s, 0, 1),
                                               jnp.swapaxes(idx_s, 0, 1), valid_s.T))
        return jnp.take_along_axis(hits.T, inv, axis=1)

    del f, d
    return jax.vmap(per_thr)(thresholds), exact


def frame_flags(det_boxes, det_scores, gt_boxes, iou_threshold: float):
    """One frame, OpenCOOD's ``caluclate_tp_fp``: (tp flags, scores), both in the frame's
    descending score order (stable). det_boxes ``[n, 5]``, det_scores ``[n]``, gt ``[m, 5]``."""
    det = np.asarray(det_boxes, float).reshape(-1, 5)
    score = np.asarray(det_scores, float).reshape(-1)
    gt = np.asarray(gt_boxes, float).reshape(-1, 5)
    order = np.argsort(-score, kind="stable")
    iou = rotated_iou(det[order], gt)
    free = np.ones(len(gt), bool)
    tp = np.zeros(len(order), bool)
    for i in range(len(order)):
        cand = np.where(free, iou[i], -1.0)
        if free.any() and cand.max() >= iou_threshold:
            tp[i] = True
            free[int(np.argmax(cand))] = False
    return tp, score[order]


def voc_ap_from_flags(tp, n_gt) -> float:
    """VOC 2010 all-point AP of TP flags already in the evaluation order (OpenCOOD's
    ``calculate_ap`` after its ordering step, and ``voc_ap``). n_gt = 0 gives 0."""
    tp = np.asarray(tp, bool).ravel()
    if n_gt <= 0:
        return 0.0
    ctp = np.cumsum(tp)
    cfp = np.cumsum(~tp)
    rec = ctp / n_gt
    prec = ctp / np.maximum(ctp + cfp, 1)
    mrec = np.concatenate([[0.0], rec, [1.0]])
    mpre = np.concatenate([[0.0], prec, [0.0]])
    mpre = np.maximum.accumulate(mpre[::-1])[::-1]
    i = np.nonzero(mrec[1:] != mrec[:-1])[0] + 1
    return float(np.sum((mrec[i] - mrec[i - 1]) * mpre[i]))


def voc_ap(tp, scores, n_gt) -> float:
    """VOC 2010 AP of flat flags and scores sorted by score together (the ``"global"``
    convention)."""
    order = np.argsort(-np.asarray(scores, float).ravel(), kind="stable")
    return voc_ap_from_flags(np.asarray(tp, bool).ravel()[order], n_gt)


def _check_convention(convention):
    if convention not in CONVENTIONS:
        from scjax.errors import InputError

        raise InputError(f"convention must be one of {list(CONVENTIONS)}, got {convention!r}")


def average_precision(det_boxes, det_scores, gt_boxes, *, iou_threshold: float,
                      convention: str = "opencood") -> float:
    """AP of a set of frames exactly as OpenCOOD's ``eval_utils`` computes it (reference).

    Args:
        det_boxes: list of ``[n_f, 5]`` arrays, one per frame (x, y, length, width, yaw in
            metres and radians); det_scores: list of ``[n_f]``; gt_boxes: list of ``[m_f, 5]``.
        iou_threshold: rotated BEV IoU a match needs (OpenCOOD: 0.3, 0.5, 0.7).
        convention: ``"opencood"`` (per-frame score order, frames concatenated; OpenCOOD's
            default) or ``"global"`` (sorted by score across frames; OpenCOOD's
            ``--global_sort_detections``). See the module docstring.

    Returns:
        AP in [0, 1].
    """
    _check_convention(convention)
    if not (len(det_boxes) == len(det_scores) == len(gt_boxes)):
        from scjax.errors import InputError

        raise InputError(f"det_boxes, det_scores, gt_boxes must list the same frames, got "
                         f"{len(det_boxes)}, {len(det_scores)}, {len(gt_boxes)}")
    flags, scores, n_gt = [], [], 0
    for det, sc, gt in zip(det_boxes, det_scores, gt_boxes, strict=True):
        t, s = frame_flags(det, sc, gt, iou_threshold)
        flags.append(t), scores.append(s)
        n_gt += np.asarray(gt).reshape(-1, 5).shape[0]
    flags = np.concatenate(flags) if flags else np.zeros(0, bool)
    if convention == "global":
        return voc_ap(flags, np.concatenate(scores) if scores else np.zeros(0), n_gt)
    return voc_ap_from_flags(flags, n_gt)


def _reverse_cummax(x):
    return np.maximum.accumulate(x[..., ::-1], axis=-1)[..., ::-1]


def _boot_opencood(tp_pf, valid_pf, counts, n_gt):
    """Bootstrap APs [T, B], frames resampled with their multiplicities ``counts`` [B, F]
    and listed in their original order (a frame drawn c times: its block repeated c times
    in place), from per-frame score-ordered flags tp_pf [T, F, D] and valid_pf [F, D].

    Only the TPs are visited: the precision envelope at a TP is the largest precision at
    this or a later TP (after a FP the precision only falls until the next TP), and a TP's
    precision follows from the detections and TPs of the frames before it in the resample
    plus its own rank in its frame.
    """
    b, f = counts.shape
    n_t = tp_pf.shape[0]
    idx = np.repeat(np.broadcast_to(np.arange(f), (b, f)).ravel(), counts.ravel()).reshape(b, f)
    n_det = valid_pf.sum(axis=1)  # [F]
    n_tp = tp_pf.sum(axis=2)  # [T, F]
    k_max = max(int(n_tp.max()), 1)
    rank = np.argsort(~tp_pf, axis=2, kind="stable")[..., :k_max]  # positions of the TPs
    live = np.arange(k_max)[None, None] < n_tp[..., None]  # [T, F, K]
    det_before = np.cumsum(n_det[idx], axis=1) - n_det[idx]  # [B, F]
    out = np.empty((n_t, b))
    for t in range(n_t):
        tp_before = np.cumsum(n_tp[t][idx], axis=1) - n_tp[t][idx]  # [B, F]
        k = np.arange(1, k_max + 1)[None, None]
        prec = (tp_before[..., None] + k) / (det_before[..., None] + rank[t][idx] + 1.0)
        prec = np.where(live[t][idx], prec, 0.0).reshape(b, -1)
        out[t] = np.sum(np.where(live[t][idx].reshape(b, -1), _reverse_cummax(prec), 0.0),
                        axis=1)
    return out / np.maximum(counts @ n_gt, 1e-12)[None]


def _boot_global(tp_g, frame_g, counts, n_gt):
    """Bootstrap APs [T, B] of the globally sorted flags tp_g [T, N] (frame_g [N]): a frame
    drawn c times enters as every one of its detections weighted by c, which gives the AP
    of the resample exactly when no two detections tie in score (the c copies of a
    detection are then adjacent, and within a run of copies of a TP the envelope is the
    precision after the run); tied distinct detections are ordered arbitrarily anyway.
    Only the TP positions are visited (see :func:`_boot_opencood`)."""
    w = counts[:, frame_g]  # [B, N]
    cw = np.cumsum(w, axis=1)
    n_gt_b = np.maximum(counts @ n_gt, 1e-12)
    out = np.empty((tp_g.shape[0], counts.shape[0]))
    for t in range(tp_g.shape[0]):
        cols = np.flatnonzero(tp_g[t])
        wt = w[:, cols]
        prec = np.cumsum(wt, axis=1) / np.maximum(cw[:, cols], 1)
        out[t] = np.sum(wt * _reverse_cummax(prec), axis=1) / n_gt_b
    return out


def ap_and_se(tp, scores, n_gt_per_frame, *, n_boot: int = 100, seed: int = 0) -> dict:
    """AP in both conventions with bootstrap standard errors, from matched flags.

    Args:
        tp: ``[T, F, D]`` bool (:func:`match_frames`), scores ``[F, D]`` (0 = padding),
            n_gt_per_frame ``[F]``.
        n_boot: bootstrap resamples of the frames (the same resamples for every threshold
            and convention); seed: their NumPy seed.

    Returns:
        ``{convention: (ap [T], se [T])}``; the APs are the reference's (float64, exactly
        :func:`voc_ap_from_flags`), the SEs the standard deviation over the resamples
        (NumPy; integer counts, so bit-reproducible from ``seed``).
    """
    tp = np.asarray(tp, bool)
    scores = np.asarray(scores, float)
    n_gt = np.asarray(n_gt_per_frame, float)
    f = scores.shape[0]
    valid = scores > 0
    tp = tp & valid[None]
    d_eff = max(int(valid.sum(axis=1).max()), 1)  # padding (score 0) sorts last: drop it
    order_pf = np.argsort(-scores, axis=1, kind="stable")[:, :d_eff]
    tp_pf = np.take_along_axis(tp, order_pf[None], axis=2)
    valid_pf = np.take_along_axis(valid, order_pf, axis=1)
    flat_s = scores[valid]
    order_g = np.argsort(-flat_s, kind="stable")
    tp_g = tp[:, valid][:, order_g]
    frame_g = np.broadcast_to(np.arange(f)[:, None], scores.shape)[valid][order_g]
    total = n_gt.sum()
    ap = {"opencood": np.array([voc_ap_from_flags(t[valid_pf], total) for t in tp_pf]),
          "global": np.array([voc_ap_from_flags(t, total) for t in tp_g])}
    if n_boot <= 0 or f < 2:
        return {c: (ap[c], np.full(len(tp), np.nan)) for c in CONVENTIONS}
    rng = np.random.default_rng(seed)
    counts = rng.multinomial(f, np.full(f, 1.0 / f), size=n_boot).astype(np.int32)  # [B, F]
    b_oc = _boot_opencood(tp_pf, valid_pf, counts, n_gt)
    b_gl = _boot_global(tp_g, frame_g, counts, n_gt)
    se = {"opencood": np.std(b_oc, axis=1, ddof=1), "global": np.std(b_gl, axis=1, ddof=1)}
    return {c: (ap[c], se[c]) for c in CONVENTIONS}


def bev_iou(pred_occupancy, true_occupancy, *, threshold: float = 0.5):
    """Vehicle BEV IoU of occupancy maps [..., H, W] pooled over every pixel given (a
    single frame: CoBEVT's dynamic-object IoU of that frame); 0 when both are empty."""
    p = np.asarray(pred_occupancy) >= threshold
    t = np.asarray(true_occupancy) >= 0.5
    inter = np.sum(p & t)
    union = np.sum(p | t)
    return float(inter / union) if union else 0.0


def rasterize_boxes(boxes, mask, pixel_centres):
    """Occupancy [F, H, W] of rotated boxes [F, N, 5] (mask [F, N]) at pixel centres [H, W, 2].

    Dense (every box against every pixel): the reference of :func:`bev_occupancy`."""
    b = jnp.asarray(boxes)
    pts = jnp.asarray(pixel_centres)[None, None]  # [1, 1, H, W, 2]
    c, s = jnp.cos(b[..., 4]), jnp.sin(b[..., 4])
    dx = pts[..., 0] - b[..., 0, None, None]
    dy = pts[..., 1] - b[..., 1, None, None]
    lx = c[..., None, None] * dx + s[..., None, None] * dy
    ly = -s[..., None, None] * dx + c[..., None, None] * dy
    inside = (jnp.abs(lx) <= 0.5 * b[..., 2, None, None]) & (jnp.abs(ly) <= 0.5 * b[..., 3, None, None])
    return jnp.any(inside & jnp.asarray(mask)[..., None, None], axis=1)


#: CoBEVT's map-view grid: 256 x 256 pixels over its 100 m x 100 m window, metres a pixel.
BEV_RESOLUTION_M = 100.0 / 256


@dataclasses.dataclass(frozen=True)
class BevGrid:
    """The map-view grid the vehicle BEV IoU is counted on (hashable: a static argument).

    ``nx`` x ``ny`` square pixels of ``resolution_m`` centred on the ego, x along the road,
    y across it; pixel (i, j) has its centre at ``((i + 0.5) r - nx r / 2, (j + 0.5) r -
    ny r / 2)``. ``max_box_m``: the longest box diagonal the grid rasterises (each box is
    tested against a patch of pixels that covers it; a larger box raises).
    """

    nx: int
    ny: int
    resolution_m: float
    max_box_m: float

    @classmethod
    def of_scene(cls, scene_cfg, resolution_m: float = BEV_RESOLUTION_M) -> BevGrid:
        """The grid over a scene's window: ``window_x_m`` along the road, and across it the
        rows the raster spans (``raster_y_m``, the road): no vehicle and no detection lies
        beyond them, so the window's other rows add to neither the intersection nor the
        union and the IoU is the whole window's."""
        nx = int(round(scene_cfg.window_x_m / resolution_m))
        ny = int(np.ceil(min(scene_cfg.raster_y_m, scene_cfg.window_y_m) / resolution_m))
        ny += ny % 2
        diag = float(np.hypot(scene_cfg.vehicle_length_m, scene_cfg.vehicle_width_m))
        return cls(nx, ny, float(resolution_m), diag)

    @property
    def patch(self) -> int:
        """Pixels per side of the patch a box is tested on: it holds every pixel centre
        within max_box_m / 2 of the box's centre wherever the centre falls in its pixel."""
        return 2 * int(np.ceil(0.5 * self.max_box_m / self.resolution_m)) + 3

    def pixel_centres(self) -> np.ndarray:
        """``[ny, nx, 2]`` pixel centres, metres."""
        r = self.resolution_m
        xs = (np.arange(self.nx) + 0.5) * r - 0.5 * self.nx * r
        ys = (np.arange(self.ny) + 0.5) * r - 0.5 * self.ny * r
        return np.stack(np.meshgrid(xs, ys, indexing="xy"), axis=-1)


@functools.partial(jax.jit, static_argnames=("grid",))
def bev_occupancy(boxes, mask, *, grid: BevGrid):
    """Occupancy ``[F, ny, nx]`` bool of rotated boxes ``[F, N, 5]`` (mask ``[F, N]``) on
    ``grid``: a pixel is occupied when its centre lies in a box (boundary included).

    Each box is tested against the ``grid.patch`` x ``grid.patch`` pixels around its centre
    and the hits are scattered into the map, so the cost grows with the boxes, not with
    boxes x pixels; the same pixels as :func:`rasterize_boxes` for boxes whose diagonal is
    at most ``grid.max_box_m``.
    """
    b = jnp.asarray(boxes, jnp.float32)
    f, n = b.shape[:2]
    r = grid.resolution_m
    half = grid.patch // 2
    x0, y0 = -0.5 * grid.nx * r, -0.5 * grid.ny * r
    # the pixel holding the box's centre, then the patch's pixels around it
    ci = jnp.floor((b[..., 0] - x0) / r).astype(jnp.int32)
    cj = jnp.floor((b[..., 1] - y0) / r).astype(jnp.int32)
    off = jnp.arange(grid.patch, dtype=jnp.int32) - half
    ix = ci[..., None, None] + off[None, None, None, :]  # [F, N, 1, P]
    iy = cj[..., None, None] + off[None, None, :, None]  # [F, N, P, 1]
    px = x0 + (ix.astype(jnp.float32) + 0.5) * r
    py = y0 + (iy.astype(jnp.float32) + 0.5) * r
    c, s = jnp.cos(b[..., 4])[..., None, None], jnp.sin(b[..., 4])[..., None, None]
    dx, dy = px - b[..., 0, None, None], py - b[..., 1, None, None]
    lx = c * dx + s * dy
    ly = -s * dx + c * dy
    inside = ((jnp.abs(lx) <= 0.5 * b[..., 2, None, None])
              & (jnp.abs(ly) <= 0.5 * b[..., 3, None, None])
              & jnp.asarray(mask)[..., None, None]
              & (ix >= 0) & (ix < grid.nx) & (iy >= 0) & (iy < grid.ny))
    dump = grid.nx * grid.ny  # pixels off the map (or outside the box) land here
    flat = jnp.where(inside, iy * grid.nx + ix, dump).reshape(f, -1)
    # every write is True, so the order of duplicate writes does not matter
    occ = jnp.zeros((f, dump + 1), bool).at[jnp.arange(f)[:, None], flat].set(True)
    return occ[:, :dump].reshape(f, grid.ny, grid.nx)


@functools.partial(jax.jit, static_argnames=("grid",))
def bev_overlap_counts(det_boxes, det_keep, gt_boxes, gt_mask, *, grid: BevGrid):
    """Per frame, the pixels of the detections' occupancy and the ground truth's that
    overlap and that either covers: ``[F, 2]`` int32 (intersection, union).

    det_boxes ``[F, D, 5]`` with det_keep ``[F, D]`` (the detections rasterised),
    gt_boxes ``[F, G, 5]`` with gt_mask ``[F, G]``.
    """
    p = bev_occupancy(det_boxes, det_keep, grid=grid)
    t = bev_occupancy(gt_boxes, gt_mask, grid=grid)
    inter = jnp.sum(p & t, axis=(1, 2), dtype=jnp.int32)
    union = jnp.sum(p | t, axis=(1, 2), dtype=jnp.int32)
    return jnp.stack([inter, union], axis=-1)


def bev_iou_and_se(counts, *, n_boot: int = 100, seed: int = 0) -> tuple[float, float]:
    """Vehicle BEV IoU of a set of frames and its bootstrap standard error.

    CoBEVT's map-view vehicle IoU (its ``inference_camera.py``: the vehicle class's IoU of
    every frame, ``cal_iou_training``, averaged over the frames): the mean over frames of
    intersection / union; a frame whose maps are both empty has no IoU and is left out
    (CoBEVT's class index fails on one).

    Args:
        counts: ``[F, 2]`` (intersection, union) pixel counts (:func:`bev_overlap_counts`).
        n_boot, seed: the resamples of the frames, drawn as :func:`ap_and_se` draws them
            (the same ``seed`` and frame count give the same resamples).

    Returns:
        (IoU, SE); NaN IoU when no frame has an IoU, NaN SE with fewer than 2 frames or
        ``n_boot <= 0``.
    """
    c = np.asarray(counts, float).reshape(-1, 2)
    f = c.shape[0]
    has = c[:, 1] > 0
    iou = np.where(has, c[:, 0] / np.maximum(c[:, 1], 1.0), 0.0)
    mean = float(iou.sum() / has.sum()) if has.any() else float("nan")
    if n_boot <= 0 or f < 2:
        return mean, float("nan")
    rng = np.random.default_rng(seed)
    w = rng.multinomial(f, np.full(f, 1.0 / f), size=n_boot).astype(np.int32)  # [B, F]
    den = w @ has.astype(float)
    boot = (w @ iou) / np.where(den > 0, den, np.nan)
    return mean, float(np.std(boot, ddof=1))
