"""bfa.Selector and bfa.Pruner against an independent numpy implementation of
docs/semantics.md ("Scores and SAW", "Selection")."""

import numpy as np
import pytest

import bfa
import spec_reference as ref

LAYOUTS = [[(4, 4), (3, 5), (2, 2)], [(5, 5)], [(3, 3), (3, 3), (3, 3), (2, 6)]]


def _check(grids, intra, inter, **opts):
    layout = bfa.ViewLayout(grids)
    kw = dict(opts)
    o = bfa.SelectionOptions(alpha=kw.get("alpha"), beta=kw.get("beta", 0.5),
                             saw=kw.get("saw_on", True), eps=kw.get("eps", 0.01),
                             normalization=kw.get("norm", "minmax"))
    got = bfa.Selector(layout, o).select(intra, inter)
    kept, per_view, refined, replaced = ref.select(intra, inter, grids, **opts)
    np.testing.assert_array_equal(got.kept, kept)
    assert got.kept.dtype == np.int64
    assert list(got.kept_per_view) == per_view
    assert got.replaced_nonfinite == replaced
    if np.asarray(intra).dtype == np.float32:  # Selector<float> reports float scores
        np.testing.assert_allclose(got.refined, refined, rtol=1e-6, atol=2e-6)
    else:
        np.testing.assert_allclose(got.refined, refined, rtol=1e-9, atol=1e-12)
    return got


@pytest.mark.parametrize("grids", LAYOUTS)
@pytest.mark.parametrize("norm", ["minmax", "max", "none"])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_saw_random_scores_match_reference(grids, norm, dtype):
    rng = np.random.default_rng(len(grids) * 7 + len(norm))
    n = sum(h * w for h, w in grids)
    for trial in range(4):
        intra = rng.random(n).astype(dtype)
        inter = rng.random(len(grids)).astype(dtype)
        _check(grids, intra, inter, norm=norm, beta=[0.5, 0.3, 0.0, 0.7][trial])


@pytest.mark.parametrize("grids", LAYOUTS)
@pytest.mark.parametrize("norm", ["minmax", "max", "none"])
def test_ties_follow_the_smaller_index(grids, norm):
    # Without SAW, scores from a few levels give exact ties within and across views.
    rng = np.random.default_rng(3)
    n = sum(h * w for h, w in grids)
    for _ in range(6):
        intra = rng.choice([0.0, 0.25, 0.5, 1.0], size=n)
        inter = rng.choice([0.5, 1.0], size=len(grids))
        _check(grids, intra, inter, saw_on=False, norm=norm)


def test_constant_and_zero_views_with_saw():
    grids = [(4, 4), (3, 3), (2, 5)]
    n = 16 + 9 + 10
    intra = np.random.default_rng(5).random(n)
    intra[16:25] = 0.0  # view 1 is all zero: R constant, refined 1 everywhere (ties)
    inter = np.array([0.9, 0.9, 0.2])
    for norm in ["minmax", "max"]:
        got = _check(grids, intra, inter, norm=norm, alpha=[0.25, 0.5, 0.1], beta=0.4)
        assert np.all(got.refined[16:25] == 1.0)


def test_nonfinite_scores_are_replaced_or_raise():
    grids = [(3, 3), (2, 2)]
    intra = np.linspace(0.1, 0.9, 13)
    intra[[2, 7]] = [np.nan, np.inf]
    inter = np.array([np.nan, 0.4])
    got = _check(grids, intra, inter)
    assert got.replaced_nonfinite == 3
    strict = bfa.Selector(bfa.ViewLayout(grids), bfa.SelectionOptions(strict=True))
    with pytest.raises(bfa.NonFiniteError):
        strict.select(intra, inter)
    with pytest.raises(ValueError):  # NonFiniteError is a ValueError
        strict.select(intra, inter)


def test_pruner_select_is_heads_then_reference():
    grids = [(4, 4), (3, 5), (2, 2)]
    layout = bfa.ViewLayout(grids)
    heads = bfa.Heads.random(12, 3, intra_hidden=[16], inter_hidden=[8], seed=4)
    tokens = np.random.default_rng(9).standard_normal((layout.num_tokens, 12))
    intra, inter = heads.score(layout, tokens)
    kept, per_view, _, _ = ref.select(intra, inter, grids)
    pruner = bfa.Pruner(heads, layout, precision="float64")
    sel = pruner.select(tokens)
    np.testing.assert_array_equal(sel.kept, kept)
    pruned, sel2 = pruner.prune(tokens)
    np.testing.assert_array_equal(pruned, tokens[kept])
    np.testing.assert_array_equal(sel2.kept, kept)
    assert pruner.output_size == len(kept)


def test_defaults_and_docstrings():
    o = bfa.SelectionOptions()
    assert (o.beta, o.saw, o.eps, o.normalization, o.strict) == (0.5, True, 0.01, "minmax", False)
    assert bfa.default_alpha(3) == [0.3, 0.2, 0.2]
    t = bfa.TrainOptions()
    assert (t.epochs, t.batch_size, t.learning_rate, t.lambda_inter) == (10, 16, 1e-3, 0.1)
    for obj in [bfa.ViewLayout, bfa.SelectionOptions, bfa.Selector, bfa.Selection, bfa.Heads,
                bfa.Pruner, bfa.Pruner.prune, bfa.aux_loss, bfa.fit, bfa.make_strategy]:
        assert obj.__doc__ and len(obj.__doc__) > 20, obj
    assert bfa.strategy_names()[-3:] == ["bfapp", "dart", "topk_external"]
