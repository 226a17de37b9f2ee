"""The module against the `bfa` CLI (the same C++ core through its files), the readers and
writers of every file, and every malformed file: errors, never a crash."""

import glob
import json
import os
import subprocess

import numpy as np
import pytest

import bfa

GRIDS = [(4, 4), (3, 5), (2, 2)]
DATA = os.environ.get("BFA_TEST_DATA_DIR",
                      os.path.join(os.path.dirname(__file__), "..", "data"))


def _cli(*args):
    exe = os.environ.get("BFA_CLI")
    if not exe or not os.path.exists(exe):
        pytest.skip("the bfa CLI is not built (BFA_CLI unset)")
    r = subprocess.run([exe, *args], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


@pytest.mark.parametrize("opts", [
    dict(),
    dict(alpha=[0.5, 0.25, 0.0], beta=0.3, norm="max"),
    dict(beta=0.6, norm="none", saw=False),
    dict(alpha=[0.1], eps=0.5),
])
def test_select_matches_cli(tmp_path, opts):
    layout = bfa.ViewLayout(GRIDS)
    rng = np.random.default_rng(len(opts))
    intra = rng.choice([0.1, 0.2, 0.7, 0.9], size=layout.num_tokens) + rng.random(layout.num_tokens) * (opts.get("saw", True))
    intra = np.clip(intra, 0, 1)
    inter = np.array([0.8, 0.3, 0.8])
    path = str(tmp_path / "scores.safetensors")
    bfa.save_scores(path, layout, intra, inter, dtype="F64")
    args = ["select", "--scores", path]
    alpha = opts.get("alpha")
    if alpha:
        args += ["--alpha", ",".join(map(str, alpha))]
        alpha = alpha * 3 if len(alpha) == 1 else alpha
    if "beta" in opts:
        args += ["--beta", str(opts["beta"])]
    if "eps" in opts:
        args += ["--eps", str(opts["eps"])]
    if "norm" in opts:
        args += ["--norm", opts["norm"]]
    if not opts.get("saw", True):
        args += ["--no-saw"]
    cli = _cli(*args)
    o = bfa.SelectionOptions(alpha=alpha, beta=opts.get("beta", 0.5), eps=opts.get("eps", 0.01),
                             normalization=opts.get("norm", "minmax"), saw=opts.get("saw", True))
    lay2, i2, e2 = bfa.load_scores(path)
    assert lay2 == layout
    np.testing.assert_array_equal(i2, intra)
    sel = bfa.Selector(layout, o).select(intra, inter)
    assert cli["kept"] == sel.kept.tolist()
    assert cli["kept_per_view"] == sel.kept_per_view.tolist()
    assert cli["K"] == len(sel.kept)


@pytest.mark.parametrize("with_cls", [False, True])
def test_prune_matches_cli(tmp_path, with_cls):
    layout = bfa.ViewLayout(GRIDS)
    d, dc = 12, 6
    heads = bfa.Heads.random(d, 3, summary_dim=dc if with_cls else None, intra_hidden=[16, 8],
                             inter_hidden=[8], activation="silu", seed=11)
    rng = np.random.default_rng(4)
    tokens = rng.standard_normal((layout.num_tokens, d))
    cls = rng.standard_normal((3, dc)) if with_cls else None
    wpath, tpath = str(tmp_path / "w.safetensors"), str(tmp_path / "t.safetensors")
    heads.save(wpath, dtype="F64")
    bfa.save_tokens(tpath, layout, tokens, cls, dtype="F64")
    cli = _cli("prune", "--weights", wpath, "--tokens", tpath, "--beta", "0.4")
    pruner = bfa.Pruner(bfa.Heads.load(wpath), layout, bfa.SelectionOptions(beta=0.4),
                        precision="float64")
    f = bfa.load_tokens(tpath)
    assert f.layout == layout
    np.testing.assert_array_equal(f.tokens, tokens)
    pruned, sel = pruner.prune(f.tokens, cls=f.cls)
    assert cli["kept"] == sel.kept.tolist()
    np.testing.assert_allclose(np.concatenate(cli["intra"]), sel.intra, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(cli["inter"], sel.inter, rtol=1e-12)
    np.testing.assert_array_equal(pruned, tokens[sel.kept])


def test_heads_roundtrip_and_from_tensors(tmp_path):
    heads = bfa.Heads.random(10, 3, intra_hidden=[7, 5], inter_hidden=[4], activation="gelu_tanh", seed=2)
    tensors = heads.to_tensors()
    assert sorted(tensors) == sorted(["intra.0.weight", "intra.0.bias", "intra.2.weight", "intra.2.bias",
                                      "intra.4.weight", "intra.4.bias", "inter.0.weight", "inter.0.bias",
                                      "inter.2.weight", "inter.2.bias"])
    assert tensors["intra.0.weight"].shape == (7, 10)
    again = bfa.Heads.from_tensors(dict(tensors, **{"policy.other": np.zeros(3)}), activation="gelu_tanh")
    layout = bfa.ViewLayout.uniform(3, 2, 3)
    x = np.random.default_rng(0).standard_normal((18, 10))
    for a, b in zip(heads.score(layout, x), again.score(layout, x)):
        np.testing.assert_array_equal(a, b)
    path = str(tmp_path / "h.safetensors")
    heads.save(path, dtype="F64")
    loaded = bfa.Heads.load(path, token_dim=10, num_views=3)
    assert loaded.activation == "gelu_tanh" and loaded.intra_widths == [10, 7, 5, 1]
    for a, b in zip(heads.score(layout, x), loaded.score(layout, x)):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match=path):
        bfa.Heads.load(path, token_dim=11)
    bad = dict(tensors)
    bad["intra.2.weight"] = np.zeros((5, 6))
    with pytest.raises(ValueError, match="intra"):
        bfa.Heads.from_tensors(bad)
    with pytest.raises(ValueError):
        bfa.Heads.from_tensors({})
    with pytest.raises(TypeError):
        bfa.Heads.from_tensors({"intra.0.weight": "x"})


def test_torch_state_dict_to_heads():
    torch = pytest.importorskip("torch")
    seq = torch.nn.Sequential(torch.nn.Linear(6, 4), torch.nn.ReLU(), torch.nn.Linear(4, 1))
    inter = torch.nn.Sequential(torch.nn.Linear(12, 2))
    sd = {f"intra.{k}": v for k, v in seq.state_dict().items()}
    sd.update({f"inter.{k}": v for k, v in inter.state_dict().items()})
    h = bfa.Heads.from_tensors(sd, activation="relu")
    assert h.intra_widths == [6, 4, 1] and h.inter_widths == [12, 2]
    np.testing.assert_array_equal(h.to_tensors()["intra.2.weight"], sd["intra.2.weight"].double().numpy())


def test_malformed_files_raise_naming_the_path():
    files = sorted(glob.glob(os.path.join(DATA, "malformed", "*.safetensors")))
    assert len(files) > 40
    for path in files:
        for reader in [bfa.Heads.load, bfa.load_tokens, bfa.load_scores, bfa.SafetensorsFile.load,
                       bfa.load_labels, bfa.FeaturesFile.open]:
            with pytest.raises(ValueError) as e:
                reader(path)
            assert os.path.basename(path) in str(e.value), (reader, path, str(e.value))


def test_unreadable_files_raise_oserror(tmp_path):
    missing = str(tmp_path / "missing.safetensors")
    readers = [bfa.Heads.load, bfa.load_tokens, bfa.load_scores, bfa.load_labels,
               bfa.FeaturesFile.open, bfa.load_boxes, bfa.load_phase_intervals]
    if hasattr(bfa.viz, "read_png"):  # a build with the pictures (BFA_VIZ)
        readers.append(bfa.viz.read_png)
    for reader in readers:
        with pytest.raises(OSError) as e:
            reader(missing)
        assert "missing.safetensors" in str(e.value)
    with pytest.raises(OSError):
        bfa.Heads.random(4, 1, intra_hidden=[], inter_hidden=[]).save(str(tmp_path / "no" / "dir.st"))
    with pytest.raises(OSError):
        bfa.Heads.load(str(tmp_path))  # a directory
    garbage = tmp_path / "garbage.safetensors"
    garbage.write_bytes(os.urandom(64))
    with pytest.raises(ValueError, match="garbage"):
        bfa.load_tokens(str(garbage))
    with pytest.raises(ValueError):
        bfa.SafetensorsFile.from_bytes(b"\x01\x00\x00\x00\x00\x00\x00\x00{")
    text = tmp_path / "boxes.txt"
    text.write_text("# episode frame view kind x0 y0 x1 y1\n0 12 0 object 1 2 3 4\n")
    for read in (bfa.SafetensorsFile.load, bfa.load_tokens, bfa.load_scores):
        with pytest.raises(ValueError, match=r"boxes.txt: not a safetensors file"):
            read(str(text))


def test_safetensors_reader_and_writer(tmp_path):
    w = bfa.SafetensorsWriter()
    w.add("a", np.arange(6.0).reshape(2, 3), dtype="F16")
    w.add("b", [1.5, 2.5], dtype="BF16")
    w.set_metadata("k", "v")
    f = bfa.SafetensorsFile.from_bytes(w.to_bytes(), "mem")
    assert f.tensors == ["a", "b"] and f.metadata == {"k": "v"} and "a" in f
    assert f.info("a") == ("F16", [2, 3])
    np.testing.assert_array_equal(f.tensor("a"), np.arange(6.0).reshape(2, 3))
    path = str(tmp_path / "x.safetensors")
    w.write(path)
    np.testing.assert_array_equal(bfa.SafetensorsFile.load(path).tensor("b"), [1.5, 2.5])


def test_cli_output_kept_indices_read_as_int64(tmp_path):
    layout = bfa.ViewLayout(GRIDS)
    rng = np.random.default_rng(3)
    scores = str(tmp_path / "scores.safetensors")
    bfa.save_scores(scores, layout, rng.random(layout.num_tokens), np.array([0.8, 0.3, 0.8]))
    kept_file = str(tmp_path / "kept.safetensors")
    cli = _cli("select", "--scores", scores, "--output", kept_file)
    f = bfa.SafetensorsFile.load(kept_file)
    assert f.info("kept") == ("I64", [cli["K"]])
    kept = f.indices("kept")
    assert kept.dtype == np.int64 and kept.tolist() == cli["kept"]
    assert f.indices("kept_per_view").tolist() == cli["kept_per_view"]
    assert f.metadata["grids"] == "4x4,3x5,2x2"
    # The CSV form, read with numpy.
    csv = str(tmp_path / "kept.csv")
    _cli("select", "--scores", scores, "--output", csv)
    table = np.loadtxt(csv, delimiter=",", skiprows=1, ndmin=2)
    assert table[:, 0].astype(np.int64).tolist() == cli["kept"]
    # An index file of older writers (F64) reads the same; a fraction does not.
    w = bfa.SafetensorsWriter()
    w.add("kept", np.array([4.0, 1.0]), dtype="F64")
    w.add("bad", np.array([0.5]), dtype="F64")
    old = bfa.SafetensorsFile.from_bytes(w.to_bytes(), "old")
    assert old.indices("kept").tolist() == [4, 1]
    with pytest.raises(ValueError, match="not an index"):
        old.indices("bad")


def test_labels_and_features_files(tmp_path):
    layout = bfa.ViewLayout([(2, 2), (1, 3)])
    rng = np.random.default_rng(1)
    eps = [bfa.EpisodeLabels(e, (rng.random((f, 7)) > 0.5).astype(np.float32),
                             np.ones((f, 2), np.float32)) for e, f in [(0, 3), (4, 2)]]
    lpath, fpath = str(tmp_path / "labels.safetensors"), str(tmp_path / "features.safetensors")
    bfa.save_labels(lpath, layout, eps, {"note": "test"})
    labels = bfa.load_labels(lpath)
    assert labels.layout == layout and [e.episode for e in labels.episodes] == [0, 4]
    np.testing.assert_array_equal(labels.episodes[1].patch, eps[1].patch)
    tok = {0: rng.standard_normal((3, 7, 5)), 4: rng.standard_normal((2, 7, 5))}
    cls = {0: rng.standard_normal((3, 2, 4)), 4: rng.standard_normal((2, 2, 4))}
    bfa.save_features(fpath, layout, tok, cls, dtype="F64")
    feats = bfa.FeaturesFile.open(fpath)
    assert feats.episodes == [0, 4] and feats.token_dim == 5 and feats.cls_dim == 4
    np.testing.assert_allclose(feats.tokens(4), tok[4], rtol=1e-6)
    np.testing.assert_allclose(feats.cls(0), cls[0], rtol=1e-6)
    bfa.check_agreement(feats, labels)
    with pytest.raises(ValueError):
        bfa.save_features(str(tmp_path / "bad.safetensors"), layout, {0: np.zeros((2, 6, 5))})
    bfa.save_features(fpath, layout, {0: tok[0]})
    with pytest.raises(ValueError, match="episode"):
        bfa.check_agreement(bfa.FeaturesFile.open(fpath), labels)
