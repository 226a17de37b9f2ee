"""The rest of the API: aux_loss (against finite differences and an independent numpy
forward), fit with its callback, every strategy by name, annotation and the pictures."""

import math

import numpy as np
import pytest

import bfa

GRIDS = [(2, 3), (3, 3), (1, 4)]
N, V, D = 19, 3, 5
# A build without libpng and Cairo (BFA_VIZ) has a bfa.viz that says so for every name.
PICTURES = hasattr(bfa.viz, "Image")


def _np_forward(t, x, prefix, act):
    """Linear, act, ..., Linear with the state_dict tensors t (an independent forward)."""
    ks = sorted({int(k.split(".")[1]) for k in t if k.startswith(prefix + ".")})
    for i, k in enumerate(ks):
        x = x @ t[f"{prefix}.{k}.weight"].T + t[f"{prefix}.{k}.bias"]
        if i + 1 < len(ks):
            x = act(x)
    return x


def _bce(z, y):
    return np.maximum(z, 0) - z * y + np.log1p(np.exp(-np.abs(z)))


def _np_aux(t, tokens, yi, yv, cls, li, le):
    relu = lambda x: np.maximum(x, 0)  # noqa: E731
    zi = _np_forward(t, tokens, "intra", relu)[:, 0]
    if cls is None:
        offs = np.cumsum([0] + [h * w for h, w in GRIDS])
        cls = np.stack([tokens[offs[v]:offs[v + 1]].mean(0) for v in range(V)])
    ze = _np_forward(t, cls.reshape(1, -1), "inter", relu)[0]
    l_intra, l_inter = _bce(zi, yi).sum(), _bce(ze, yv).mean()
    return le * l_inter + li * l_intra, l_intra, l_inter


@pytest.mark.parametrize("with_cls", [False, True])
def test_aux_loss_value_and_gradients(with_cls):
    layout = bfa.ViewLayout(GRIDS)
    rng = np.random.default_rng(0)
    dc = 4 if with_cls else D
    heads = bfa.Heads.random(D, V, summary_dim=dc, intra_hidden=[6], inter_hidden=[5],
                             activation="relu", seed=1)
    tokens = rng.standard_normal((N, D))
    cls = rng.standard_normal((V, dc)) if with_cls else None
    yi = (rng.random(N) > 0.5).astype(float)
    yv = np.array([1.0, 0.0, 1.0])
    r = bfa.aux_loss(heads, tokens, yi, yv, layout, cls=cls, lambda_inter=0.3, lambda_intra=0.2)
    t = heads.to_tensors()
    loss, li, le = _np_aux(t, tokens, yi, yv, cls, 0.2, 0.3)
    assert math.isclose(r.loss, loss, rel_tol=1e-12)
    assert math.isclose(r.intra, li, rel_tol=1e-12) and math.isclose(r.inter, le, rel_tol=1e-12)
    assert tuple(r) == (r.loss, r.intra, r.inter)
    assert sorted(r.grads) == sorted(t)
    h = 1e-6
    for name in ["intra.0.weight", "intra.2.bias", "inter.0.weight", "inter.2.bias"]:
        flat = t[name].reshape(-1)
        for j in [0, flat.size // 2, flat.size - 1]:
            tp, tm = {k: v.copy() for k, v in t.items()}, {k: v.copy() for k, v in t.items()}
            tp[name].reshape(-1)[j] += h
            tm[name].reshape(-1)[j] -= h
            fd = (_np_aux(tp, tokens, yi, yv, cls, 0.2, 0.3)[0] -
                  _np_aux(tm, tokens, yi, yv, cls, 0.2, 0.3)[0]) / (2 * h)
            assert abs(r.grads[name].reshape(-1)[j] - fd) < 1e-6, (name, j)
    for g, x in [(0, 1), (7, 3), (18, 0)]:
        tp, tm = tokens.copy(), tokens.copy()
        tp[g, x] += h
        tm[g, x] -= h
        fd = (_np_aux(t, tp, yi, yv, cls, 0.2, 0.3)[0] - _np_aux(t, tm, yi, yv, cls, 0.2, 0.3)[0]) / (2 * h)
        assert abs(r.d_tokens[g, x] - fd) < 1e-6
    if with_cls:
        assert r.d_cls.shape == (V, dc)
        cp, cm = cls.copy(), cls.copy()
        cp[1, 2] += h
        cm[1, 2] -= h
        fd = (_np_aux(t, tokens, yi, yv, cp, 0.2, 0.3)[0] - _np_aux(t, tokens, yi, yv, cm, 0.2, 0.3)[0]) / (2 * h)
        assert abs(r.d_cls[1, 2] - fd) < 1e-6
    else:
        assert r.d_cls is None and r.d_summaries.shape == (V, D)


def test_aux_loss_batch_is_the_mean():
    layout = bfa.ViewLayout(GRIDS)
    rng = np.random.default_rng(2)
    heads = bfa.Heads.random(D, V, intra_hidden=[6], inter_hidden=[5], seed=3)
    tokens = rng.standard_normal((2, N, D))
    yi = (rng.random((2, N)) > 0.5).astype(float)
    yv = np.ones((2, V))
    rb = bfa.aux_loss(heads, tokens, yi, yv, layout)
    r0 = bfa.aux_loss(heads, tokens[0], yi[0], yv[0], layout)
    r1 = bfa.aux_loss(heads, tokens[1], yi[1], yv[1], layout)
    assert math.isclose(rb.loss, (r0.loss + r1.loss) / 2, rel_tol=1e-14)
    for k in rb.grads:
        np.testing.assert_allclose(rb.grads[k], (r0.grads[k] + r1.grads[k]) / 2, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(rb.d_tokens[1], r1.d_tokens / 2, rtol=1e-12, atol=1e-15)
    with pytest.raises(ValueError, match="label"):
        bfa.aux_loss(heads, tokens[0], yi[0] * 2, yv[0], layout)
    with pytest.raises(ValueError, match="patch_labels"):
        bfa.aux_loss(heads, tokens, yi[0], yv, layout)


def test_fit_calls_back_every_epoch_and_lowers_the_loss():
    layout = bfa.ViewLayout(GRIDS)
    rng = np.random.default_rng(5)
    tokens = rng.standard_normal((12, N, D))
    yi = (tokens[:, :, 0] > 0).astype(float)  # learnable from the tokens
    yv = np.tile([1.0, 0.0, 1.0], (12, 1))
    data = bfa.Dataset(layout, tokens, yi, yv)
    heads = bfa.Heads.random(D, V, intra_hidden=[8], inter_hidden=[4], seed=0)
    before = bfa.evaluate(heads, data).aux_loss
    seen = []
    hist = bfa.fit(heads, data, bfa.TrainOptions(epochs=5, batch_size=4, learning_rate=1e-2),
                   on_epoch=seen.append)
    assert [r.epoch for r in seen] == [1, 2, 3, 4, 5] and len(hist) == 5
    assert hist[-1].steps == 15
    assert bfa.evaluate(heads, data).aux_loss < before
    again = bfa.Heads.random(D, V, intra_hidden=[8], inter_hidden=[4], seed=0)
    bfa.fit(again, data, bfa.TrainOptions(epochs=5, batch_size=4, learning_rate=1e-2))
    for k, v in heads.to_tensors().items():
        np.testing.assert_array_equal(v, again.to_tensors()[k])  # deterministic

    def stop(report):
        if report.epoch == 2:
            raise KeyboardInterrupt("stop here")

    with pytest.raises(KeyboardInterrupt, match="stop here"):
        bfa.fit(heads, data, bfa.TrainOptions(epochs=5), on_epoch=stop)
    with pytest.raises(ValueError, match="batch_size"):
        bfa.fit(heads, data, bfa.TrainOptions(batch_size=0))


def test_fit_stops_early_and_keeps_the_best_epoch():
    layout = bfa.ViewLayout(GRIDS)
    rng = np.random.default_rng(6)
    tokens = rng.standard_normal((12, N, D))
    yi = (tokens[:, :, 0] > 0).astype(float)
    yv = np.tile([1.0, 0.0, 1.0], (12, 1))
    train = bfa.Dataset(layout, tokens[:8], yi[:8], yv[:8])
    held = bfa.Dataset(layout, tokens[8:], yi[8:], yv[8:])

    def start():
        return bfa.Heads.random(D, V, intra_hidden=[8], inter_hidden=[4], seed=1)

    # min_delta above any loss: only epoch 1 improves, so patience 2 stops after epoch 3,
    # and keep_best returns the weights of a one-epoch fit.
    o = bfa.TrainOptions(epochs=9, batch_size=4, learning_rate=1e-2, patience=2, min_delta=1e9,
                         keep_best=True)
    assert (o.patience, o.min_delta, o.keep_best) == (2, 1e9, True)
    best = start()
    hist = bfa.fit(best, train, o, heldout=held)
    assert [r.epoch for r in hist] == [1, 2, 3]
    assert [r.best_epoch for r in hist] == [1, 1, 1]
    assert [r.epochs_without_improvement for r in hist] == [0, 1, 2]
    one = start()
    bfa.fit(one, train, bfa.TrainOptions(epochs=1, batch_size=4, learning_rate=1e-2), heldout=held)
    for k, v in best.to_tensors().items():
        np.testing.assert_array_equal(v, one.to_tensors()[k])
    with pytest.raises(ValueError, match="no held-out set"):
        bfa.fit(start(), train, o)
    with pytest.raises(ValueError, match="patience=-1"):
        bfa.fit(start(), train, bfa.TrainOptions(patience=-1), heldout=held)


def test_every_strategy_runs_by_name():
    layout = bfa.ViewLayout(GRIDS)
    rng = np.random.default_rng(1)
    intra, inter = rng.random(N).astype(np.float32), rng.random(V).astype(np.float32)
    tokens = rng.standard_normal((N, D)).astype(np.float32)
    budget = None
    for name in bfa.strategy_names():
        s = bfa.make_strategy(name, layout, bfa.StrategyOptions(seed=3))
        r = s.run(intra=intra, inter=inter, tokens=tokens, external=intra)
        budget = budget or s.budget
        assert s.budget == budget and s.name == name
        if r.kind == "indices":
            assert np.all(np.diff(r.kept) > 0) and r.kept.dtype == np.int64
            assert sum(r.kept_per_view) == len(r.kept)
            if not r.adaptive_size:
                assert len(r.kept) == budget
        else:
            assert r.pooled.shape[1] == D and len(r.pooled_grids) == V
    bfapp = bfa.make_strategy("bfapp", layout).run(intra=intra, inter=inter)
    np.testing.assert_array_equal(bfapp.kept, bfa.Selector(layout).select(intra, inter).kept)
    assert bfa.paper_label("bfapp") == "Our BFA++"
    with pytest.raises(ValueError, match="flat"):
        bfa.make_strategy("nope", layout)
    with pytest.raises(ValueError):
        bfa.make_strategy("dart", layout).run(intra=intra)  # needs tokens
    assert sum(bfa.split_budget(layout, 7, [1.0, 1.0, 2.0])) == 7
    assert len(bfa.pool_target_grids(layout, 8)) == V


def test_grids_are_rows_then_cols():
    layout = bfa.ViewLayout(GRIDS)
    assert layout.grids == GRIDS
    # pool's grids fit in their view's grid, rows in rows and columns in columns (the 1x4 view
    # pools to one row)
    for budget in (4, 8):
        for (h, w), (ph, pw) in zip(GRIDS, bfa.pool_target_grids(layout, budget)):
            assert 1 <= ph <= h and 1 <= pw <= w
    tokens = np.random.default_rng(5).standard_normal((N, D)).astype(np.float32)
    r = bfa.make_strategy("pool", layout).run(tokens=tokens)
    for (h, w), (ph, pw), n in zip(GRIDS, r.pooled_grids, r.kept_per_view):
        assert ph <= h and pw <= w and ph * pw == n


def test_annotation_functions():
    lab = bfa.patch_labels_from_boxes([(0, 0, 14, 14), bfa.Box(20, 30, 29, 31)], (3, 3), (14, 14))
    assert lab.dtype == np.float32
    np.testing.assert_array_equal(lab, [1, 0, 0, 0, 0, 0, 0, 1, 1])  # x 20-29 meets columns 1, 2
    mask = np.zeros((42, 42), np.uint8)
    mask[41, 41] = 1
    np.testing.assert_array_equal(bfa.patch_labels_from_mask(mask, (3, 3), 14), [0] * 8 + [1])
    r = bfa.ImageResize.with_pad(640, 480, 224, 224)
    assert r.pad_top > 0 and r.pad_left == 0
    b = r.map((0, 0, 640, 480))
    assert b.x0 == 0 and b.x1 == 224 and b.y0 > 0
    roles = bfa.CameraRoles.paper_default()
    np.testing.assert_array_equal(bfa.view_labels_from_phases(roles, ["approaching", bfa.Phase.moving_with_object]), [1, 0, 1])
    np.testing.assert_array_equal(bfa.view_labels_from_interaction(roles, [True, False]), [1, 1, 0])
    assert bfa.boxes_interact([(0, 0, 2, 2)], [(1, 1, 3, 3)])
    assert not bfa.boxes_interact([(0, 0, 1, 1)], [(1, 1, 3, 3)])
    table = bfa.parse_phase_intervals("0 0 approaching 0 4\n0 0 moving-with-object 5 9\n")
    assert len(table) == 2 and table.phase(0, 0, 6) == bfa.Phase.moving_with_object
    assert bfa.parse_phase_intervals(bfa.format_phase_intervals(table)) == table
    with pytest.raises(ValueError):
        bfa.parse_phase_intervals("0 0 dancing 0 4\n")
    with pytest.raises(ValueError):
        bfa.patch_labels_from_mask(np.zeros((5, 5), np.float32).astype(np.uint8), (3, 3), 14)
    with pytest.raises(TypeError):
        bfa.patch_labels_from_mask(np.zeros((42, 42), np.float32), (3, 3), 14)
    with pytest.raises(TypeError, match="grid"):
        bfa.patch_labels_from_boxes([(0, 0, 1, 1)], (2.5, 3), 14)
    with pytest.raises(TypeError, match="patch"):
        bfa.patch_labels_from_boxes([(0, 0, 1, 1)], (2, 3), (14, "a"))
    with pytest.raises(ValueError, match="box 1"):
        bfa.patch_labels_from_boxes([(0, 0, 1, 1), (0, 1)], (2, 3), 14)


def test_annotate_an_episode():
    text = "0 0 0 target 0 0 14 14\n0 1 0 target 14 14 28 28\n"
    boxes = bfa.parse_boxes(text)
    assert len(boxes.boxes) == 2
    cfg = bfa.AnnotationConfig([bfa.ViewGeometry((2, 2), (14, 14))], bfa.CameraRoles(1, 0, []))
    eps = bfa.annotate(boxes, cfg)
    assert len(eps) == 1 and eps[0].num_frames == 2
    np.testing.assert_array_equal(eps[0].patch, [[1, 0, 0, 0], [0, 0, 0, 1]])


@pytest.mark.skipif(not PICTURES, reason="this bfa was built without the pictures (BFA_VIZ)")
def test_pictures():
    layout = bfa.ViewLayout(GRIDS)
    o = bfa.viz.HeatmapOptions()
    o.title = "S_intra"
    im = bfa.viz.render_heatmap(layout, np.linspace(0, 1, N), options=o)
    assert im.width > 0 and im.pixels.shape == (im.height, im.width, 3)
    png = bfa.viz.encode_png(im)
    assert png[:4] == b"\x89PNG"
    back = bfa.viz.decode_png(png)
    np.testing.assert_array_equal(back.pixels, im.pixels)
    cam = bfa.viz.Image(np.full((30, 45, 3), 100, np.uint8))
    ov = bfa.viz.render_kept_overlay(layout, [0, 5, 10], images=[cam, cam, cam])
    assert ov.width > 0
    # every kept index shows: selections one token apart draw different overlays
    kept = bfa.viz.render_kept_overlay(layout, [0, 5, 10]).pixels
    for other in ([1, 5, 10], [0, 5, 11]):
        assert not np.array_equal(kept, bfa.viz.render_kept_overlay(layout, other).pixels)
    np.testing.assert_array_equal(kept, bfa.viz.render_kept_overlay(layout, np.array([0, 5, 10])).pixels)
    fig = bfa.viz.kept_overlay_figure(layout, [0, 5, 10])
    np.testing.assert_array_equal(fig.rasterise().pixels, kept)
    tl = bfa.viz.render_inter_timeline(np.random.default_rng(0).random((20, 3)))
    assert tl.height > 0
    assert tuple(bfa.viz.viridis(0.0)) == (68, 1, 84)
    st = bfa.viz.stack_vertical([im, tl], gap=4)
    assert st.height == im.height + tl.height + 4
    fig = bfa.viz.heatmap_figure(layout, np.linspace(0, 1, N), options=o)
    assert (fig.width, fig.height) == (im.width, im.height)
    np.testing.assert_array_equal(fig.rasterise().pixels, im.pixels)
    assert any(b.text == "S_intra" for b in fig.text_boxes)
    pl = bfa.viz.placement_for("pad", 160, 120, (8, 8), 14)
    assert (pl.y0, pl.y1) == (1.0, 7.0)
    ph = bfa.viz.TimelinePhase(0, 9, "reach", lane="arm 0")
    opt = bfa.viz.TimelineOptions()
    opt.phases = [ph]
    tf = bfa.viz.inter_timeline_figure(np.full((20, 3), 0.5), opt)
    assert any(b.text == "arm 0" for b in tf.text_boxes)
    with pytest.raises(ValueError):
        bfa.viz.render_heatmap(layout, np.zeros(N - 1))
    with pytest.raises(ValueError):
        bfa.viz.decode_png(b"not a png")
    with pytest.raises(ValueError):
        bfa.viz.Image(np.zeros((4, 4), np.uint8))


@pytest.mark.skipif(PICTURES, reason="this bfa has the pictures")
def test_no_pictures_says_why():
    for name in ("Image", "render_heatmap", "write_png"):
        with pytest.raises(AttributeError, match="built without the pictures.*libpng"):
            getattr(bfa.viz, name)
    import bfa.viz as v  # the submodule is there all the same
    assert "built without the pictures" in v.__doc__
