"""Detection evaluator: AP at BEV IoU thresholds, VOC-style, OpenCOOD's convention, and BEV IoU.

OpenCOOD (``opencood/utils/eval_utils.py``): in every frame the detections are sorted by
score and each, in turn, is a true positive when its best IoU with a not yet matched
ground-truth box reaches the threshold (that box is then used up), otherwise a false
positive; the flags of all frames are then sorted by score together, and AP is the VOC 2010
all-point area under the interpolated precision envelope, with recall padded by 0 and 1
(``voc_ap``). Boxes are BEV rotated rectangles (x, y, length, width, yaw).

Two IoU routines: :func:`rotated_iou` (NumPy, exact for any yaw, convex-polygon clipping)
and :func:`aligned_iou` (JAX, exact when every yaw is a multiple of pi / 2, as on the
straight highway of the scenes, where it is used inside the batched table build).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

IOU_THRESHOLDS = (0.3, 0.5, 0.7)


def box_corners(boxes):
    """Corners [..., 4, 2] (counter-clockwise) of boxes [..., 5] (x, y, l, w, yaw)."""
    b = np.asarray(boxes, float)
    c, s = np.cos(b[..., 4]), np.sin(b[..., 4])
    hl, hw = 0.5 * b[..., 2], 0.5 * b[..., 3]
    lx = np.stack([hl, -hl, -hl, hl], axis=-1)
    ly = np.stack([hw, hw, -hw, -hw], axis=-1)
    x = b[..., 0, None] + c[..., None] * lx - s[..., None] * ly
    y = b[..., 1, None] + s[..., None] * lx + c[..., None] * ly
    return np.stack([x, y], axis=-1)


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


def aligned_iou(a, b):
    """IoU [..., N, M] of boxes a [..., N, 5], b [..., M, 5] whose yaws are multiples of pi/2."""
    def extent(x):
        swap = jnp.abs(jnp.sin(x[..., 4])) > 0.5
        ex = jnp.where(swap, x[..., 3], x[..., 2]) * 0.5
        ey = jnp.where(swap, x[..., 2], x[..., 3]) * 0.5
        return x[..., 0], x[..., 1], ex, ey

    ax, ay, aex, aey = extent(a)
    bx, by, bex, bey = extent(b)
    ix = jnp.clip(jnp.minimum(ax[..., :, None] + aex[..., :, None], bx[..., None, :] + bex[..., None, :])
                  - jnp.maximum(ax[..., :, None] - aex[..., :, None], bx[..., None, :] - bex[..., None, :]),
                  0.0)
    iy = jnp.clip(jnp.minimum(ay[..., :, None] + aey[..., :, None], by[..., None, :] + bey[..., None, :])
                  - jnp.maximum(ay[..., :, None] - aey[..., :, None], by[..., None, :] - bey[..., None, :]),
                  0.0)
    inter = ix * iy
    union = (4 * aex * aey)[..., :, None] + (4 * bex * bey)[..., None, :] - inter
    return inter / jnp.maximum(union, 1e-12)


@jax.jit
def match_frames(det_boxes, det_scores, gt_boxes, gt_mask, thresholds=jnp.array(IOU_THRESHOLDS)):
    """OpenCOOD per-frame greedy matching, batched over frames and IoU thresholds.

    det_boxes [F, D, 5], det_scores [F, D] (0 = padding), gt_boxes [F, G, 5], gt_mask [F, G].
    Returns tp [T, F, D] bool (false for padding); detections keep their input order.
    """
    iou = aligned_iou(det_boxes, gt_boxes)  # [F, D, G]
    order = jnp.argsort(-det_scores, axis=1)
    iou_s = jnp.take_along_axis(iou, order[..., None], axis=1)
    valid_s = jnp.take_along_axis(det_scores, order, axis=1) > 0

    def per_thr(thr):
        def step(free, inp):
            row, ok = inp  # [F, G], [F]
            cand = jnp.where(free, row, -1.0)
            best = jnp.argmax(cand, axis=1)
            best_iou = jnp.max(cand, axis=1)
            hit = ok & (best_iou >= thr)
            free = free & ~(hit[:, None] & (jnp.arange(row.shape[1])[None] == best[:, None]))
            return free, hit

        _, hits = jax.lax.scan(step, gt_mask, (jnp.swapaxes(iou_s, 0, 1), valid_s.T))
        hits = hits.T  # [F, D] in sorted order
        inv = jnp.argsort(order, axis=1)
        return jnp.take_along_axis(hits, inv, axis=1)

    return jax.vmap(per_thr)(thresholds)


def voc_ap(tp, scores, n_gt):
    """VOC 2010 AP from flat tp flags and scores of every detection of a set of frames.

    Mirrors OpenCOOD's ``calculate_ap`` + ``voc_ap``. ``n_gt`` = ground-truth boxes in those
    frames. An empty set of ground truth gives AP 0.
    """
    tp = np.asarray(tp, bool).ravel()
    scores = np.asarray(scores, float).ravel()
    if n_gt <= 0:
        return 0.0
    order = np.argsort(-scores, kind="stable")
    tp = tp[order]
    ctp = np.cumsum(tp)
    cfp = np.cumsum(~tp)
    rec = ctp / n_gt
    prec = ctp / np.maximum(ctp + cfp, 1)
    mrec = np.concatenate([[0.0], rec, [1.0]])
    mpre = np.concatenate([[0.0], prec, [0.0]])
    mpre = np.maximum.accumulate(mpre[::-1])[::-1]
    i = np.nonzero(mrec[1:] != mrec[:-1])[0] + 1
    return float(np.sum((mrec[i] - mrec[i - 1]) * mpre[i]))


def ap_with_bootstrap(tp, scores, n_gt_per_frame, *, n_boot: int = 200, seed: int = 0):
    """AP of a set of frames and its bootstrap standard error (frames resampled).

    tp [F, D] bool, scores [F, D] (0 = padding, ignored), n_gt_per_frame [F].
    Returns (ap, se). Resampling weights every frame's detections and ground truth by its
    multiplicity, so one sort serves all resamples.
    """
    tp = np.asarray(tp, bool)
    scores = np.asarray(scores, float)
    n_gt = np.asarray(n_gt_per_frame, float)
    f, _ = scores.shape
    valid = scores > 0
    frame_of = np.broadcast_to(np.arange(f)[:, None], scores.shape)[valid]
    s, t = scores[valid], tp[valid]
    ap = voc_ap(t, s, n_gt.sum())
    if n_boot <= 0 or f < 2:
        return ap, float("nan")
    order = np.argsort(-s, kind="stable")
    t, frame_of = t[order], frame_of[order]
    rng = np.random.default_rng(seed)
    w = rng.multinomial(f, np.full(f, 1.0 / f), size=n_boot).astype(float)  # [B, F]
    wd = w[:, frame_of]  # [B, N]
    ctp = np.cumsum(wd * t, axis=1)
    cfp = np.cumsum(wd * ~t, axis=1)
    tot = np.maximum(w @ n_gt, 1e-12)[:, None]
    rec = ctp / tot
    prec = np.where(ctp + cfp > 0, ctp / np.maximum(ctp + cfp, 1e-12), 0.0)
    b = w.shape[0]
    mrec = np.concatenate([np.zeros((b, 1)), rec, np.ones((b, 1))], axis=1)
    mpre = np.concatenate([np.zeros((b, 1)), prec, np.zeros((b, 1))], axis=1)
    mpre = np.maximum.accumulate(mpre[:, ::-1], axis=1)[:, ::-1]
    aps = np.sum(np.diff(mrec, axis=1) * mpre[:, 1:], axis=1)
    return ap, float(np.std(aps, ddof=1))


def bev_iou(pred_occupancy, true_occupancy, *, threshold: float = 0.5):
    """Vehicle BEV IoU of occupancy maps [..., H, W] (CoBEVT's dynamic-object IoU)."""
    p = np.asarray(pred_occupancy) >= threshold
    t = np.asarray(true_occupancy) >= 0.5
    inter = np.sum(p & t)
    union = np.sum(p | t)
    return float(inter / union) if union else 0.0


def rasterize_boxes(boxes, mask, pixel_centres):
    """Occupancy [F, H, W] of rotated boxes [F, N, 5] (mask [F, N]) at pixel centres [H, W, 2]."""
    b = jnp.asarray(boxes)
    pts = jnp.asarray(pixel_centres)[None, None]  # [1, 1, H, W, 2]
    c, s = jnp.cos(b[..., 4]), jnp.sin(b[..., 4])
    dx = pts[..., 0] - b[..., 0, None, None]
    dy = pts[..., 1] - b[..., 1, None, None]
    lx = c[..., None, None] * dx + s[..., None, None] * dy
    ly = -s[..., None, None] * dx + c[..., None, None] * dy
    inside = (jnp.abs(lx) <= 0.5 * b[..., 2, None, None]) & (jnp.abs(ly) <= 0.5 * b[..., 3, None, None])
    return jnp.any(inside & jnp.asarray(mask)[..., None, None], axis=1)
