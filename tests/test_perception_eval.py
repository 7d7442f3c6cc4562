"""Evaluator: rotated IoU vs shapely, OpenCOOD's matching and VOC AP vs literal references."""

from __future__ import annotations

import numpy as np
import pytest
import shapely.geometry as sg

from scjax.perception import evaluate


def _poly(b):
    return sg.Polygon(evaluate.box_corners(np.asarray(b))[:])


def _shapely_iou(a, b):
    pa, pb = _poly(a), _poly(b)
    inter = pa.intersection(pb).area
    return inter / (pa.area + pb.area - inter)


def _random_boxes(rng, n, *, aligned=False):
    xy = rng.uniform(-4, 4, (n, 2))
    lw = np.stack([rng.uniform(1, 6, n), rng.uniform(0.5, 3, n)], axis=1)
    yaw = (rng.integers(0, 4, n) * np.pi / 2) if aligned else rng.uniform(-np.pi, np.pi, n)
    return np.concatenate([xy, lw, yaw[:, None]], axis=1)


def test_rotated_iou_matches_shapely():
    rng = np.random.default_rng(0)
    a, b = _random_boxes(rng, 30), _random_boxes(rng, 25)
    got = evaluate.rotated_iou(a, b)
    want = np.array([[_shapely_iou(x, y) for y in b] for x in a])
    np.testing.assert_allclose(got, want, atol=1e-9)
    assert (want > 0.05).sum() > 30  # the sample really overlaps


def test_rotated_iou_identity_and_disjoint():
    b = np.array([[1.0, 2.0, 4.5, 1.9, 0.3]])
    assert evaluate.rotated_iou(b, b)[0, 0] == pytest.approx(1.0)
    far = b + np.array([[20.0, 0, 0, 0, 0]])
    assert evaluate.rotated_iou(b, far)[0, 0] == 0.0


def test_aligned_iou_equals_rotated_for_right_angles():
    rng = np.random.default_rng(1)
    a, b = _random_boxes(rng, 20, aligned=True), _random_boxes(rng, 15, aligned=True)
    np.testing.assert_allclose(np.asarray(evaluate.aligned_iou(a, b)), evaluate.rotated_iou(a, b),
                               atol=1e-5)


def _voc_ap_opencood(rec, prec):
    """Literal transcription of OpenCOOD's list-based ``voc_ap`` (the reference)."""
    rec = list(rec)
    prec = list(prec)
    rec.insert(0, 0.0)
    rec.append(1.0)
    mrec = rec[:]
    prec.insert(0, 0.0)
    prec.append(0.0)
    mpre = prec[:]
    for i in range(len(mpre) - 2, -1, -1):
        mpre[i] = max(mpre[i], mpre[i + 1])
    i_list = [i for i in range(1, len(mrec)) if mrec[i] != mrec[i - 1]]
    return sum((mrec[i] - mrec[i - 1]) * mpre[i] for i in i_list)


def _match_reference(det, score, gt, iou_thr):
    """OpenCOOD ``caluclate_tp_fp`` for one frame, with shapely IoU."""
    order = np.argsort(-score)
    gts = list(gt)
    tp = np.zeros(len(det), bool)
    for i in order:
        if not gts:
            continue
        ious = np.array([_shapely_iou(det[i], g) for g in gts])
        if ious.max() >= iou_thr:
            tp[i] = True
            gts.pop(int(np.argmax(ious)))
    return tp


def test_match_and_ap_against_reference():
    rng = np.random.default_rng(2)
    f, d, g = 12, 8, 6
    gt = np.zeros((f, g, 5))
    gt[..., 0] = rng.uniform(-40, 40, (f, g))
    gt[..., 1] = rng.choice([-5.25, -1.75, 1.75, 5.25], (f, g))
    gt[..., 2], gt[..., 3] = 4.5, 1.9
    gt[..., 4] = rng.choice([0.0, np.pi], (f, g))
    gmask = rng.uniform(size=(f, g)) < 0.8
    src = rng.integers(0, g, (f, d))
    det = np.take_along_axis(gt, src[..., None], axis=1).copy()
    det[..., 0] += rng.normal(0, 0.6, (f, d))
    det[..., 1] += rng.normal(0, 0.25, (f, d))
    det[..., 4] = 0.0
    score = rng.uniform(0.05, 1.0, (f, d)) * (rng.uniform(size=(f, d)) < 0.85)
    tp = np.asarray(evaluate.match_frames(det, score, gt, gmask))
    for ti, thr in enumerate(evaluate.IOU_THRESHOLDS):
        flags, scores = [], []
        for i in range(f):
            v = score[i] > 0
            ref = _match_reference(det[i][v], score[i][v], gt[i][gmask[i]], thr)
            np.testing.assert_array_equal(tp[ti, i][v], ref)
            assert not tp[ti, i][~v].any()
            flags.append(ref), scores.append(score[i][v])
        flags, scores = np.concatenate(flags), np.concatenate(scores)
        o = np.argsort(-scores)
        ctp = np.cumsum(flags[o])
        cfp = np.cumsum(~flags[o])
        want = _voc_ap_opencood(ctp / gmask.sum(), ctp / (ctp + cfp))
        assert evaluate.voc_ap(flags, scores, gmask.sum()) == pytest.approx(want, abs=1e-12)
        ap, se = evaluate.ap_with_bootstrap(tp[ti], score, gmask.sum(1), n_boot=50)
        assert ap == pytest.approx(want, abs=1e-12)
        assert 0 < se < 0.5


def test_ap_perfect_and_empty():
    assert evaluate.voc_ap([True, True], [0.9, 0.8], 2) == pytest.approx(1.0)
    assert evaluate.voc_ap([True], [0.9], 2) == pytest.approx(0.5)
    assert evaluate.voc_ap([], [], 0) == 0.0


def test_bootstrap_se_shrinks_with_frames():
    rng = np.random.default_rng(3)

    def fake(f):
        tp = rng.uniform(size=(f, 10)) < 0.7
        sc = rng.uniform(0.1, 1, (f, 10))
        return evaluate.ap_with_bootstrap(tp, sc, np.full(f, 10), n_boot=200)[1]

    assert fake(400) < 0.7 * fake(50)


def test_bev_iou_and_rasterize():
    from scjax.perception.scenes import SceneConfig

    pix = SceneConfig().pixel_centres()
    boxes = np.array([[[0.3, 1.75, 4.5, 1.9, 0.0], [20.0, -5.25, 4.5, 1.9, np.pi]]])
    occ = np.asarray(evaluate.rasterize_boxes(boxes, np.array([[True, True]]), pix))
    assert 2 * 4 * 2 <= occ.sum() <= 2 * 5 * 2
    assert evaluate.bev_iou(occ, occ) == 1.0
    assert evaluate.bev_iou(np.zeros_like(occ), occ) == 0.0
