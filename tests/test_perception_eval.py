"""Evaluator: rotated IoU (both routines) vs shapely, OpenCOOD's matching and VOC AP in both
conventions vs literal transcriptions of ``opencood/utils/eval_utils.py`` (DerrickXuNu/OpenCOOD)."""

from __future__ import annotations

import numpy as np
import pytest
import shapely.geometry as sg

from scjax.errors import InputError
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


@pytest.mark.parametrize("aligned", [False, True])
def test_rotated_iou_jax_matches_shapely(aligned):
    rng = np.random.default_rng(1 + aligned)
    a, b = _random_boxes(rng, 30, aligned=aligned), _random_boxes(rng, 25, aligned=aligned)
    got = np.asarray(evaluate.rotated_iou_jax(a[:, None], b[None]))
    want = np.array([[_shapely_iou(x, y) for y in b] for x in a])
    np.testing.assert_allclose(got, want, atol=2e-6)
    assert (want > 0.05).sum() > 30


def test_rotated_iou_jax_shared_and_touching_edges():
    """Boxes whose edges lie on one line: counted once when shared, never when only touching."""
    b = np.array([[1.0, 2.0, 4.5, 1.9, 0.3],
                  [1.0, 2.0, 4.5, 1.9, 0.3 + np.pi],  # the same rectangle
                  [3.0, 2.0, 4.5, 1.9, 0.0],  # long edges on the lines of the next box's
                  [1.0, 2.0 + 1.9, 4.5, 1.9, 0.0],  # touches box 4 from outside
                  [1.0, 2.0, 4.5, 1.9, 0.0],
                  [1.0, 2.0, 2.0, 1.9, 0.0]])  # inside box 4, sharing both long edges
    got = np.asarray(evaluate.rotated_iou_jax(b[:, None], b[None]))
    want = np.array([[_shapely_iou(x, y) for y in b] for x in b])
    np.testing.assert_allclose(got, want, atol=2e-6)
    assert got[3, 4] == 0.0 and got[5, 4] == pytest.approx(2.0 / 4.5)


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
    det[..., 4] = rng.normal(0, 0.15, (f, d)) + rng.choice([0.0, np.pi], (f, d))  # any yaw
    score = rng.uniform(0.05, 1.0, (f, d)) * (rng.uniform(size=(f, d)) < 0.85)
    tp, exact = evaluate.match_frames(det, score, gt, gmask)
    tp = np.asarray(tp)
    assert bool(exact)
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
        res = evaluate.ap_and_se(tp, score, gmask.sum(1), n_boot=50)
        assert res["global"][0][ti] == pytest.approx(want, abs=1e-12)
        assert 0 < res["global"][1][ti] < 0.5


def test_match_candidates_exact_flag():
    """A crowd closer than the detection's reach than n_candidates: flagged, and taking every
    box as a candidate gives the reference's flags."""
    gt = np.array([[[0.0, 0.0, 4.5, 1.9, 0.0], [0.5, 0.3, 4.5, 1.9, 0.0],
                    [-0.4, -0.2, 4.5, 1.9, 0.0], [0.2, -0.4, 4.5, 1.9, 0.0]]])
    det = gt[:, :2] + np.array([0.1, 0.0, 0, 0, 0])
    score = np.array([[0.9, 0.8]])
    mask = np.ones((1, 4), bool)
    _, exact = evaluate.match_frames(det, score, gt, mask, n_candidates=2)
    assert not bool(exact)
    tp, exact = evaluate.match_frames(det, score, gt, mask, n_candidates=4)
    assert bool(exact)
    for ti, thr in enumerate(evaluate.IOU_THRESHOLDS):
        np.testing.assert_array_equal(np.asarray(tp)[ti, 0], _match_reference(det[0], score[0],
                                                                              gt[0], thr))


def test_average_precision_hand_worked():
    """Two frames, one box each. Frame 1: a hit at 0.9, a miss at 0.3; frame 2: a miss at
    0.8, a hit at 0.6. opencood order T F | F T: precision 1, 1/2, 1/3, 1/2 at recall 1/2,
    1/2, 1/2, 1, envelope 1 and 1/2: AP = 0.5 * 1 + 0.5 * 0.5 = 0.75. Global order 0.9 T,
    0.8 F, 0.6 T, 0.3 F: precision 1, 1/2, 2/3, 1/2, envelope 1 and 2/3: AP = 5/6."""
    g1 = np.array([[0.0, 0.0, 4.5, 1.9, 0.0]])
    g2 = np.array([[10.0, 3.5, 4.5, 1.9, 0.4]])
    d1 = np.array([[0.2, 0.0, 4.5, 1.9, 0.05], [30.0, 0.0, 4.5, 1.9, 0.0]])
    d2 = np.array([[-20.0, 0.0, 4.5, 1.9, 0.0], [10.1, 3.5, 4.5, 1.9, 0.35]])
    s1, s2 = np.array([0.9, 0.3]), np.array([0.8, 0.6])
    args = ([d1, d2], [s1, s2], [g1, g2])
    assert evaluate.average_precision(*args, iou_threshold=0.5) == pytest.approx(0.75)
    assert evaluate.average_precision(*args, iou_threshold=0.5,
                                      convention="global") == pytest.approx(5 / 6)
    # a rotated pair: IoU of d2[1] with g2 is about 0.89, no hit at 0.95
    assert evaluate.average_precision(*args, iou_threshold=0.95) == 0.0
    with pytest.raises(InputError, match="convention"):
        evaluate.average_precision(*args, iou_threshold=0.5, convention="voc")


def _synthetic_frames(rng, f=40):
    """Detections whose scores are offset per frame (uncalibrated across frames), with
    yaws anywhere: the two conventions disagree."""
    dets, scores, gts = [], [], []
    for _ in range(f):
        m = rng.integers(1, 6)
        gt = _random_boxes(rng, m) * np.array([6, 6, 1, 1, 1])
        hit = gt[rng.uniform(size=m) < 0.7] + rng.normal(0, 0.1, (1, 5)) * np.array([1, 1, 0, 0, 1])
        junk = _random_boxes(rng, rng.integers(0, 5)) + np.array([60.0, 0, 0, 0, 0])
        det = np.concatenate([hit, junk])
        offset = rng.uniform(-0.4, 0.4)
        raw = np.concatenate([rng.uniform(0.5, 1.0, len(hit)), rng.uniform(0.3, 0.9, len(junk))])
        sc = 1 / (1 + np.exp(-4 * (raw + offset - 0.6)))  # in (0, 1), no ties
        dets.append(det), scores.append(sc), gts.append(gt)
    return dets, scores, gts


def test_conventions_differ_and_match_literal_reference():
    rng = np.random.default_rng(7)
    dets, scores, gts = _synthetic_frames(rng)
    n_gt = sum(len(g) for g in gts)
    got = {}
    for conv in evaluate.CONVENTIONS:
        got[conv] = evaluate.average_precision(dets, scores, gts, iou_threshold=0.5,
                                               convention=conv)
        flags, sc = [], []
        for d, s, g in zip(dets, scores, gts, strict=True):
            t = _match_reference(d, s, g, 0.5)
            o = np.argsort(-s, kind="stable")
            flags.append(t[o]), sc.append(s[o])
        flags, sc = np.concatenate(flags), np.concatenate(sc)
        if conv == "global":
            flags = flags[np.argsort(-sc, kind="stable")]
        ctp, cfp = np.cumsum(flags), np.cumsum(~flags)
        assert got[conv] == pytest.approx(_voc_ap_opencood(ctp / n_gt, ctp / (ctp + cfp)),
                                          abs=1e-12)
    assert abs(got["opencood"] - got["global"]) > 0.05


def _pad(dets, scores, gts):
    f = len(dets)
    d_max, g_max = max(len(d) for d in dets), max(len(g) for g in gts)
    db, ds = np.zeros((f, d_max, 5)), np.zeros((f, d_max))
    gb, gm = np.zeros((f, g_max, 5)), np.zeros((f, g_max), bool)
    for i, (d, s, g) in enumerate(zip(dets, scores, gts, strict=True)):
        db[i, :len(d)], ds[i, :len(d)] = d, s
        gb[i, :len(g)], gm[i, :len(g)] = g, True
    return db, ds, gb, gm


def test_batched_path_equals_reference_both_conventions():
    rng = np.random.default_rng(8)
    dets, scores, gts = _synthetic_frames(rng, f=30)
    db, ds, gb, gm = _pad(dets, scores, gts)
    tp, exact = evaluate.match_frames(db, ds, gb, gm)
    assert bool(exact)
    res = evaluate.ap_and_se(np.asarray(tp), ds, gm.sum(1), n_boot=20)
    for conv in evaluate.CONVENTIONS:
        for ti, thr in enumerate(evaluate.IOU_THRESHOLDS):
            want = evaluate.average_precision(dets, scores, gts, iou_threshold=thr,
                                              convention=conv)
            assert res[conv][0][ti] == pytest.approx(want, abs=1e-12)


def test_bootstrap_resamples_are_exact():
    """Each bootstrap AP equals the AP of the resample listed explicitly: the frames drawn,
    in their original order (opencood), each as often as drawn."""
    rng = np.random.default_rng(9)
    dets, scores, gts = _synthetic_frames(rng, f=12)
    db, ds, gb, gm = _pad(dets, scores, gts)
    tp = np.asarray(evaluate.match_frames(db, ds, gb, gm)[0])
    counts = rng.multinomial(12, np.full(12, 1 / 12), size=5).astype(np.int32)
    valid = ds > 0
    order = np.argsort(-ds, axis=1, kind="stable")
    tp_pf = np.take_along_axis(tp, order[None], axis=2)
    v_pf = np.take_along_axis(valid, order, axis=1)
    oc = evaluate._boot_opencood(tp_pf, v_pf, counts, gm.sum(1).astype(float))
    og = np.argsort(-ds[valid], kind="stable")
    frame_g = np.broadcast_to(np.arange(12)[:, None], ds.shape)[valid][og]
    gl = evaluate._boot_global(tp[:, valid][:, og], frame_g, counts, gm.sum(1).astype(float))
    for b in range(len(counts)):
        pick = np.repeat(np.arange(12), counts[b])
        for conv, got in (("opencood", oc), ("global", gl)):
            want = evaluate.average_precision([dets[i] for i in pick], [scores[i] for i in pick],
                                              [gts[i] for i in pick], iou_threshold=0.5,
                                              convention=conv)
            assert got[1, b] == pytest.approx(want, abs=1e-6)


def test_flags_of_the_table_build_equal_the_reference():
    """The build's own path (scenes, rasters, fusion net, detect_and_match) on real scenes
    gives exactly the reference's TP / FP flags, hence its AP in both conventions."""
    import jax
    import jax.numpy as jnp

    from scjax import ap_table
    from scjax.perception import fusion, nn, pipeline

    params = nn.load_params(ap_table.default_path() / "weights.npz")
    pf = {k[7:]: v for k, v in params.items() if k.startswith("fusion/")}
    setup = pipeline.Setup()
    s = 32
    sb = pipeline.draw_scenes(jax.random.PRNGKey(5), s, np.full((s, 2), np.nan), setup=setup)
    ego = pipeline.render_ego(jax.random.PRNGKey(6), sb, setup)
    col = jnp.stack([pipeline.render_collaborator(jax.random.PRNGKey(7 + j), sb, j, 0.3, setup)
                     for j in range(2)], axis=1)
    mask = jnp.ones((s, 2), bool)
    tp, sc, ng, bev = pipeline.detect_and_match(pf, ego, col, mask, sb.gt_boxes, sb.gt_mask,
                                                setup=setup)
    boxes, score = fusion.detect(pf, fusion.pool_inputs(ego, col, mask), scene_cfg=setup.scene,
                                 score_floor=setup.fusion.score_floor)
    boxes, gt, gm = np.asarray(boxes), np.asarray(sb.gt_boxes), np.asarray(sb.gt_mask)
    np.testing.assert_array_equal(np.asarray(score), sc)
    dets = [boxes[f][sc[f] > 0] for f in range(s)]
    scs = [sc[f][sc[f] > 0] for f in range(s)]
    gts = [gt[f][gm[f]] for f in range(s)]
    for ti, thr in enumerate(evaluate.IOU_THRESHOLDS):
        for f in range(s):
            ref, _ = evaluate.frame_flags(dets[f], scs[f], gts[f], thr)
            np.testing.assert_array_equal(tp[ti, f][sc[f] > 0][np.argsort(-scs[f], kind="stable")],
                                          ref)
    # the map-view IoU's counts: the kept detections and the ground truth rasterised densely
    pix = pipeline.bev_grid(setup).pixel_centres().astype(np.float32)
    keep = sc >= setup.fusion.bev_score_threshold
    assert keep.any() and (~keep & (sc > 0)).any()
    p = np.asarray(evaluate.rasterize_boxes(boxes, keep, pix))
    t = np.asarray(evaluate.rasterize_boxes(gt, gm, pix))
    np.testing.assert_array_equal(bev, np.stack([(p & t).sum((1, 2)), (p | t).sum((1, 2))], 1))
    summ = pipeline.ap_summary(tp, sc, ng, n_boot=10)
    for conv in evaluate.CONVENTIONS:
        for t in (50, 70):
            want = evaluate.average_precision(dets, scs, gts, iou_threshold=t / 100,
                                              convention=conv)
            assert summ[f"ap{t}_{conv}"] == pytest.approx(want, abs=1e-12)
    assert summ["ap50"] == summ["ap50_opencood"]


def test_ap_perfect_and_empty():
    assert evaluate.voc_ap([True, True], [0.9, 0.8], 2) == pytest.approx(1.0)
    assert evaluate.voc_ap([True], [0.9], 2) == pytest.approx(0.5)
    assert evaluate.voc_ap([], [], 0) == 0.0


def test_bootstrap_se_shrinks_with_frames():
    rng = np.random.default_rng(3)

    def fake(f):
        tp = rng.uniform(size=(1, f, 10)) < 0.7
        sc = rng.uniform(0.1, 1, (f, 10))
        res = evaluate.ap_and_se(tp, sc, np.full(f, 10), n_boot=200)
        return np.array([res[c][1][0] for c in evaluate.CONVENTIONS])

    assert (fake(400) < 0.7 * fake(50)).all()


def test_bev_iou_and_rasterize():
    from scjax.perception.scenes import SceneConfig

    pix = SceneConfig().pixel_centres()
    boxes = np.array([[[0.3, 1.75, 4.5, 1.9, 0.0], [20.0, -5.25, 4.5, 1.9, np.pi]]])
    occ = np.asarray(evaluate.rasterize_boxes(boxes, np.array([[True, True]]), pix))
    assert 2 * 4 * 2 <= occ.sum() <= 2 * 5 * 2
    assert evaluate.bev_iou(occ, occ) == 1.0
    assert evaluate.bev_iou(np.zeros_like(occ), occ) == 0.0


# --- map-view vehicle IoU -----------------------------------------------------------------

def _vehicle_boxes(rng, f, n, *, half_x=50.0, half_y=12.0):
    """Vehicle-sized boxes at any yaw, some hanging over the grid's edges."""
    xy = rng.uniform([-half_x - 2, -half_y - 2], [half_x + 2, half_y + 2], (f, n, 2))
    lw = np.broadcast_to([4.5, 1.9], (f, n, 2)) * rng.uniform(0.6, 1.0, (f, n, 1))
    yaw = rng.uniform(-np.pi, np.pi, (f, n, 1))
    return np.concatenate([xy, lw, yaw], -1), rng.uniform(size=(f, n)) < 0.8


def test_bev_occupancy_equals_the_dense_raster():
    """The patch-and-scatter raster marks exactly the pixels the dense one (every box
    against every pixel centre) marks."""
    from scjax.perception.scenes import SceneConfig

    grid = evaluate.BevGrid.of_scene(SceneConfig())
    assert (grid.nx, grid.ny) == (256, 62)
    boxes, mask = _vehicle_boxes(np.random.default_rng(0), 6, 30)
    got = np.asarray(evaluate.bev_occupancy(boxes, mask, grid=grid))
    want = np.asarray(evaluate.rasterize_boxes(boxes.astype(np.float32), mask,
                                               grid.pixel_centres().astype(np.float32)))
    np.testing.assert_array_equal(got, want)


def test_bev_occupancy_against_shapely():
    """Reference: shapely polygons of the boxes' corners, their union tested at every pixel
    centre (``intersects_xy``: the boundary counts); pixels within 1e-4 m of a box edge may
    go either way in float32."""
    shapely = pytest.importorskip("shapely")
    from shapely.ops import unary_union

    grid = evaluate.BevGrid(nx=120, ny=40, resolution_m=0.25, max_box_m=5.0)
    pix = grid.pixel_centres().reshape(-1, 2)
    boxes, mask = _vehicle_boxes(np.random.default_rng(1), 4, 12, half_x=15.0, half_y=5.0)
    got = np.asarray(evaluate.bev_occupancy(boxes, mask, grid=grid)).reshape(4, -1)
    for fi in range(4):
        polys = [shapely.Polygon(c) for c in evaluate.box_corners(boxes[fi][mask[fi]])]
        union = unary_union(polys)
        want = shapely.intersects_xy(union, pix[:, 0], pix[:, 1])
        near = shapely.distance(union.boundary, shapely.points(pix)) < 1e-4
        assert (got[fi] == want)[~near].all()
        assert want.sum() > 0


@pytest.mark.parametrize("res", [0.05, evaluate.BEV_RESOLUTION_M])
def test_bev_iou_of_two_axis_aligned_boxes_against_the_closed_form(res):
    """Two axis-aligned boxes: IoU = overlap / (A1 + A2 - overlap) with the overlap the
    product of the interval overlaps. The raster's area differs from a box's by at most a
    pixel row along each side, so the IoU agrees to O(perimeter r / area)."""
    rng = np.random.default_rng(2)
    grid = evaluate.BevGrid(nx=int(round(20 / res)), ny=int(round(10 / res)), resolution_m=res,
                            max_box_m=6.0)
    for _ in range(20):
        a = np.array([rng.uniform(-3, 3), rng.uniform(-2, 2), 4.5, 1.9, 0.0])
        b = a + np.array([rng.uniform(-3, 3), rng.uniform(-1.5, 1.5), 0, 0, 0])
        ox = max(0.0, min(a[0] + 2.25, b[0] + 2.25) - max(a[0] - 2.25, b[0] - 2.25))
        oy = max(0.0, min(a[1] + 0.95, b[1] + 0.95) - max(a[1] - 0.95, b[1] - 0.95))
        want = ox * oy / (2 * 4.5 * 1.9 - ox * oy)
        c = np.asarray(evaluate.bev_overlap_counts(a[None, None], np.ones((1, 1), bool),
                                                   b[None, None], np.ones((1, 1), bool),
                                                   grid=grid))
        got = c[0, 0] / c[0, 1]
        tol = 2 * (4.5 + 1.9) * res / (4.5 * 1.9) * 2
        assert got == pytest.approx(want, abs=tol)


def test_bev_iou_and_se_against_a_direct_bootstrap():
    """The mean of the frames' IoUs (frames with nothing on either map left out) and the
    standard deviation over the very resamples ``ap_and_se`` draws, recomputed frame list by
    frame list."""
    rng = np.random.default_rng(3)
    f = 30
    union = rng.integers(0, 400, f)
    union[[4, 11]] = 0
    inter = (union * rng.uniform(0, 1, f)).astype(int)
    counts = np.stack([inter, union], 1)
    iou, se = evaluate.bev_iou_and_se(counts, n_boot=50, seed=7)
    has = union > 0
    assert iou == pytest.approx(np.mean(inter[has] / union[has]), abs=1e-12)
    w = np.random.default_rng(7).multinomial(f, np.full(f, 1.0 / f), size=50)
    boot = []
    for b in range(50):
        pick = np.repeat(np.arange(f), w[b])
        pick = pick[union[pick] > 0]
        boot.append(np.mean(inter[pick] / union[pick]))
    assert se == pytest.approx(np.std(boot, ddof=1), rel=1e-9)
    assert np.isnan(evaluate.bev_iou_and_se(np.zeros((3, 2)), n_boot=5)[0])
    assert np.isnan(evaluate.bev_iou_and_se(counts[:1], n_boot=5)[1])
    # a perfect map is 1 in every frame, with no spread
    assert evaluate.bev_iou_and_se(np.full((5, 2), 9), n_boot=5) == (1.0, 0.0)
