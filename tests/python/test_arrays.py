"""Array exchange: zero copy (memory addresses), dtypes, strides, out=, and every bad array."""

import threading
import time

import numpy as np
import pytest

import bfa

GRIDS = [(4, 4), (3, 5), (2, 2)]
N, D = 35, 8


@pytest.fixture(scope="module")
def setup():
    layout = bfa.ViewLayout(GRIDS)
    heads = bfa.Heads.random(D, 3, intra_hidden=[16], inter_hidden=[8], seed=1)
    tokens = np.random.default_rng(2).standard_normal((N, D)).astype(np.float32)
    return layout, heads, tokens


def test_no_copy_of_numpy_tokens_addresses(setup):
    _, _, tokens = setup
    info = bfa._array_info(tokens)
    assert info["address"] == tokens.ctypes.data
    assert info["strides"] == [D, 1]
    wide = np.zeros((N, 3 * D), np.float32)
    view = wide[:, D:2 * D]  # row stride 3D, contiguous rows
    info = bfa._array_info(view)
    assert info["address"] == view.ctypes.data == wide.ctypes.data + 4 * D
    assert info["strides"] == [3 * D, 1]
    ro = np.frombuffer(tokens.tobytes(), np.float32).reshape(N, D)  # read-only: buffer protocol
    assert bfa._array_info(ro)["address"] == ro.ctypes.data


def test_no_copy_of_torch_tokens_addresses():
    torch = pytest.importorskip("torch")
    t = torch.randn(N, 2 * D)[:, :D]
    info = bfa._array_info(t)
    assert info["address"] == t.data_ptr()
    assert info["strides"] == [2 * D, 1]
    b = torch.randn(N, D).to(torch.bfloat16)
    info = bfa._array_info(b)
    assert info["address"] == b.data_ptr() and info["dtype"] == "bfloat16"


def test_prune_reads_the_callers_memory(setup):
    # Changing the caller's array after the view was taken changes what C++ reads: the
    # pruned rows are the new values (no snapshot copy inside the module).
    layout, heads, tokens = setup
    pruner = bfa.Pruner(heads, layout)
    x = tokens.copy()
    pruned, sel = pruner.prune(x)
    np.testing.assert_array_equal(pruned, x[sel.kept])
    x *= 2.0
    pruned2, sel2 = pruner.prune(x)
    np.testing.assert_array_equal(pruned2, x[sel2.kept])


def test_out_is_written_in_place(setup):
    layout, heads, tokens = setup
    pruner = bfa.Pruner(heads, layout)
    out = np.full((pruner.output_size, D), -1, np.float32)
    address = out.ctypes.data
    pruned, sel = pruner.prune(tokens, out=out)
    assert pruned is out and out.ctypes.data == address
    np.testing.assert_array_equal(out, tokens[sel.kept])
    torch = pytest.importorskip("torch")
    tout = torch.empty(pruner.output_size, D)
    p2, sel2 = pruner.prune(torch.from_numpy(tokens), out=tout)
    assert p2 is tout
    np.testing.assert_array_equal(tout.numpy(), tokens[sel2.kept])


@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.float16])
def test_dtypes_and_strided_views_give_the_same_selection(setup, dtype):
    layout, heads, tokens = setup
    pruner = bfa.Pruner(heads, layout)
    x = tokens.astype(dtype)
    ref = pruner.select(np.ascontiguousarray(x))
    wide = np.zeros((N, 2 * D + 3), dtype)
    wide[:, 3:3 + D] = x
    view = wide[:, 3:3 + D]
    pruned, sel = pruner.prune(view)
    np.testing.assert_array_equal(sel.kept, ref.kept)
    assert pruned.dtype == dtype
    np.testing.assert_array_equal(pruned, x[sel.kept])
    every_other = np.zeros((2 * N, D), dtype)
    every_other[::2] = x
    np.testing.assert_array_equal(pruner.select(every_other[::2]).kept, ref.kept)


def test_bf16_torch_tokens():
    torch = pytest.importorskip("torch")
    layout = bfa.ViewLayout(GRIDS)
    heads = bfa.Heads.random(D, 3, intra_hidden=[16], inter_hidden=[8], seed=1)
    t = torch.randn(N, D, generator=torch.Generator().manual_seed(0)).to(torch.bfloat16)
    pruner = bfa.Pruner(heads, layout)
    pruned, sel = pruner.prune(t)
    assert isinstance(pruned, torch.Tensor) and pruned.dtype == torch.bfloat16
    kept = torch.from_numpy(sel.kept.copy())
    assert torch.equal(pruned, t.index_select(0, kept))
    # The same values in float32 are the same scores (bf16 converts exactly to float).
    ref = pruner.select(t.float().numpy())
    np.testing.assert_array_equal(sel.kept, ref.kept)
    np.testing.assert_array_equal(sel.intra, ref.intra)
    # A strided bf16 view.
    wide = torch.zeros(N, 3 * D, dtype=torch.bfloat16)
    wide[:, D:2 * D] = t
    _, sel3 = pruner.prune(wide[:, D:2 * D])
    np.testing.assert_array_equal(sel3.kept, sel.kept)


def test_side_arrays_are_gathered(setup):
    layout, heads, tokens = setup
    pruner = bfa.Pruner(heads, layout)
    pos = np.arange(N, dtype=np.int64)
    emb = np.random.default_rng(0).standard_normal((N, 5))
    emb_out = np.zeros((pruner.output_size, 5))
    _, sel = pruner.prune(tokens, side=[pos, (emb, emb_out)])
    np.testing.assert_array_equal(sel.side[0], sel.kept)
    assert sel.side[1] is emb_out
    np.testing.assert_array_equal(emb_out, emb[sel.kept])


def test_prune_batch_two_threads_equals_single_calls(setup):
    layout, heads, _ = setup
    rng = np.random.default_rng(8)
    batch = rng.standard_normal((5, N, D)).astype(np.float32)
    single = bfa.Pruner(heads, layout)
    multi = bfa.Pruner(heads, layout, max_batch=5, threads=2)
    pruned, sels = multi.prune_batch(batch)
    assert pruned.shape == (5, single.output_size, D) and len(sels) == 5
    for b in range(5):
        p, s = single.prune(batch[b])
        np.testing.assert_array_equal(sels[b].kept, s.kept)
        np.testing.assert_array_equal(pruned[b], p)


def test_gil_is_released_during_prune_batch():
    layout = bfa.ViewLayout.uniform(3, 16, 16)
    heads = bfa.Heads.random(256, 3, intra_hidden=[256], inter_hidden=[16], seed=3)
    batch = np.random.default_rng(0).standard_normal((8, layout.num_tokens, 256)).astype(np.float32)
    pruner = bfa.Pruner(heads, layout, max_batch=8, threads=2)
    out = np.empty((8, pruner.output_size, 256), np.float32)
    pruner.prune_batch(batch, out=out)  # warm up
    stamps, stop = [], threading.Event()

    def ticker():
        while not stop.is_set():
            stamps.append(time.perf_counter())
            time.sleep(0.0005)

    th = threading.Thread(target=ticker)
    th.start()
    time.sleep(0.01)
    calls = []
    for _ in range(40):
        t0 = time.perf_counter()
        pruner.prune_batch(batch, out=out)
        t1 = time.perf_counter()
        calls.append((t0, t1))
        if sum(b - a for a, b in calls) > 0.4:
            break
    stop.set()
    th.join()
    # The ticker ran strictly inside the calls' middle halves: only possible when C++ ran
    # without the GIL.
    inside = sum(1 for s in stamps for a, b in calls
                 if a + 0.25 * (b - a) < s < b - 0.25 * (b - a))
    assert inside >= 3, (inside, len(stamps), [b - a for a, b in calls])


# ---------------------------------------------------------------- bad arrays


def _raises(exc, fn, *words):
    with pytest.raises(exc) as e:
        fn()
    for w in words:
        assert w in str(e.value), (w, str(e.value))


def test_bad_token_arrays_raise(setup):
    layout, heads, tokens = setup
    p = bfa.Pruner(heads, layout)
    _raises(ValueError, lambda: p.prune(tokens[:, :5]), "tokens", "D=5", "D=8")
    _raises(ValueError, lambda: p.prune(tokens[:30]), "tokens", "N=35")
    _raises(ValueError, lambda: p.prune(tokens[0]), "tokens", "shape [8]")
    _raises(ValueError, lambda: p.prune(tokens.reshape(1, 1, N, D)), "tokens")
    _raises(ValueError, lambda: p.prune(np.stack([tokens, tokens])), "tokens", "prune_batch")
    _raises(TypeError, lambda: p.prune(tokens.astype(np.int32)), "tokens", "int32")
    _raises(TypeError, lambda: p.prune(tokens.tolist()), "tokens", "list")
    _raises(TypeError, lambda: p.prune(None), "tokens", "None")
    _raises(TypeError, lambda: p.prune("abc"), "tokens")
    _raises(ValueError, lambda: p.prune(np.asfortranarray(tokens)), "tokens", "contiguous last axis")
    _raises(ValueError, lambda: p.prune(tokens[::-1]), "tokens", "negative stride")
    raw = np.zeros(N * D * 4 + 1, np.uint8)
    misaligned = raw[1:].view(np.float32).reshape(N, D)
    _raises(ValueError, lambda: p.prune(misaligned), "tokens", "aligned")
    cplx = np.zeros((N, D), np.complex64)
    _raises(TypeError, lambda: p.prune(cplx), "tokens")
    _raises(ValueError, lambda: p.prune(np.zeros((N, 0), np.float32)), "tokens")
    _raises(ValueError, lambda: p.prune(np.zeros((0, D), np.float32)), "tokens")


def test_bad_cls_out_and_side_raise(setup):
    layout, heads, tokens = setup
    p = bfa.Pruner(heads, layout)
    k = p.output_size
    _raises(TypeError, lambda: p.prune(tokens, cls=np.zeros((3, D))), "cls", "float64")
    _raises(ValueError, lambda: p.prune(tokens, cls=np.zeros((2, D), np.float32)), "cls", "[V, D_c]")
    _raises(ValueError, lambda: p.prune(tokens, out=np.zeros((k + 1, D), np.float32)), "out", str(k))
    _raises(TypeError, lambda: p.prune(tokens, out=np.zeros((k, D))), "out", "float64")
    ro = np.zeros((k, D), np.float32)
    ro.setflags(write=False)
    _raises(ValueError, lambda: p.prune(tokens, out=ro), "out", "writable")
    _raises(ValueError, lambda: p.prune(tokens, side=[np.zeros(N + 1)]), "side")
    _raises(TypeError, lambda: p.prune(tokens, side=[np.zeros(N, np.uint8)]), "side[0]")
    _raises(TypeError, lambda: p.prune(tokens, side=[(np.zeros(N), np.zeros(k, np.float32))]), "side[0]")
    _raises(ValueError, lambda: p.prune_batch(np.zeros((2, N, D), np.float32)), "max_batch=1")
    q = bfa.Pruner(heads, layout, max_batch=4)
    batch = np.zeros((4, N, 2 * D), np.float32)[:, :, :D]
    q.prune_batch(batch)  # batch stride = N * row stride: accepted
    _raises(ValueError, lambda: q.prune_batch(np.zeros((4, N, D), np.float32)[::2]), "batch stride")


def test_bad_configuration_raises_value_error(setup):
    layout, heads, _ = setup
    _raises(ValueError, lambda: bfa.ViewLayout([]), "V=0")
    _raises(ValueError, lambda: bfa.ViewLayout([(0, 3)]), "view 0")
    _raises(ValueError, lambda: bfa.ViewLayout([(1, 2, 3)]), "(rows, cols)")
    _raises(ValueError, lambda: bfa.SelectionOptions(normalization="median"), "median")
    _raises(ValueError, lambda: bfa.Pruner(heads, bfa.ViewLayout([(2, 2)])), "V=1")
    _raises(ValueError, lambda: bfa.Pruner(heads, layout, bfa.SelectionOptions(beta=1.0)), "beta")
    _raises(ValueError, lambda: bfa.Pruner(heads, layout, max_batch=0), "max_batch")
    _raises(ValueError, lambda: bfa.Pruner(heads, layout, precision="float16"), "precision")
    sel = bfa.Selector(layout)
    _raises(ValueError, lambda: sel.select(np.zeros(N - 1), np.zeros(3)), "intra", "N=35")
    _raises(ValueError, lambda: sel.select(np.zeros(N), np.zeros(2)), "inter", "V=3")
    _raises(TypeError, lambda: sel.select(object(), np.zeros(3)), "intra")
    _raises(ValueError, lambda: bfa.Heads.random(8, 3, activation="tanh"), "tanh")
    _raises(ValueError, lambda: heads.score(layout, np.zeros((N, 4))), "D=4")


def test_every_dtype_and_stride_agrees_with_the_spec_reference(setup):
    torch = pytest.importorskip("torch")
    import spec_reference as ref

    layout, heads, tokens = setup
    wide = torch.randn(N, 3 * D, generator=torch.Generator().manual_seed(5))
    inputs = [tokens, tokens.astype(np.float16), tokens.astype(np.float64),
              wide[:, D:2 * D], wide.to(torch.bfloat16)[:, :D]]
    for precision in ["float32", "float64"]:
        pruner = bfa.Pruner(heads, layout, precision=precision)
        for x in inputs:
            pruned, sel = pruner.prune(x)
            kept, per_view, _, _ = ref.select(sel.intra, sel.inter, GRIDS)
            np.testing.assert_array_equal(sel.kept, kept)
            assert list(sel.kept_per_view) == per_view
            xs = x.float().numpy() if isinstance(x, torch.Tensor) else x
            ps = pruned.float().numpy() if isinstance(pruned, torch.Tensor) else pruned
            np.testing.assert_array_equal(ps, xs[kept])


def test_head_precision_is_a_keyword_of_its_own(setup):
    # head_precision (the heads' GEMM arithmetic) next to precision (the scalar type).
    layout, heads, tokens = setup
    ref = bfa.Pruner(heads, layout)
    assert ref.head_precision == "fp32"
    _, want = ref.prune(tokens)
    assert ref.head_precision_run == "fp32"
    for hp in ["bf16", "int8"]:
        # Asked for speed: bf16 runs only on CPUs with AVX-512 BF16 (its vdpbf16ps
        # kernel), int8 on every kernel set but the baseline, else fp32; forced, the
        # reduced arithmetic runs wherever it is.
        p = bfa.Pruner(heads, layout, head_precision=hp)
        assert p.head_precision == hp and p.precision == "float32"
        assert p.head_precision_run in ("fp32", hp)
        forced = bfa.Pruner(heads, layout, head_precision=hp, force_head_precision=True)
        assert forced.head_precision == hp and forced.head_precision_run == hp
        for q in (p, forced):
            _, sel = q.prune(tokens)
            assert len(sel.kept) == len(want.kept)
            assert len(set(sel.kept) & set(want.kept)) >= len(want.kept) - 3
            assert np.max(np.abs(np.asarray(sel.intra) - np.asarray(want.intra))) < 0.05
        _, sel = p.prune(tokens)
        if p.head_precision_run == "fp32":
            np.testing.assert_array_equal(sel.intra, want.intra)
        else:  # it runs what forcing runs
            np.testing.assert_array_equal(sel.intra, forced.prune(tokens)[1].intra)
    _raises(ValueError, lambda: bfa.Pruner(heads, layout, head_precision="fp16"),
            "head_precision", "fp16")
    # rescore_fraction: forwarded to PrunerOptions (0: the reduced precision alone; the
    # range is the library's, [0, 1]).
    assert ref.rescore_fraction > 0
    alone = bfa.Pruner(heads, layout, head_precision="int8", force_head_precision=True,
                       rescore_fraction=0.0)
    wide = bfa.Pruner(heads, layout, head_precision="int8", force_head_precision=True,
                      rescore_fraction=1.0)
    assert alone.rescore_fraction == 0.0 and wide.rescore_fraction == 1.0
    a, b = alone.select(tokens), wide.select(tokens)
    assert np.count_nonzero(np.asarray(a.intra) != np.asarray(b.intra)) > 0
    np.testing.assert_array_equal(a.inter, b.inter)
    for f in (-0.5, 2.0):
        _raises(ValueError, lambda: bfa.Pruner(heads, layout, rescore_fraction=f),
                "rescore_fraction", "[0, 1]")
    _raises(ValueError, lambda: bfa.Pruner(heads, layout, precision="float64",
                                           head_precision="int8"), "float64", "int8")
