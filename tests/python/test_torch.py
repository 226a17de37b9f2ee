"""bfa.torch: the heads as an nn.Module, their loss, their file, pruning on torch tensors.

References: the `bfa` CLI (BFA_CLI) and the compiled module (bfa.Heads, bfa.aux_loss,
bfa.Pruner) -- the C++ core the module must agree with. Tests that need one of them skip
when it is not built.
"""

import json
import math
import os
import pickle
import pickletools
import subprocess
import sys

import pytest

torch = pytest.importorskip("torch")

import bfa.torch as bt  # noqa: E402
from bfa.torch import _write_safetensors  # noqa: E402

LAYOUT = [(2, 3), (3, 3), (1, 4)]  # N = 6 + 9 + 4 = 19, V = 3
N = 19


def _cli():
    path = os.environ.get("BFA_CLI")
    if not path or not os.path.exists(path):
        pytest.skip("the bfa CLI is not built (BFA_CLI unset)")
    return path


def _run_cli(*args):
    r = subprocess.run([_cli(), *args], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def _write_tokens(path, layout, tokens, cls=None):
    """tokens.{v} [H_v, W_v, D] and cls [V, D_c] (docs/file-formats.md)."""
    parts, off = [], 0
    for v, (h, w) in enumerate(layout):
        parts.append((f"tokens.{v}", tokens[off : off + h * w].reshape(h, w, -1)))
        off += h * w
    if cls is not None:
        parts.append(("cls", cls))
    _write_safetensors(path, parts, {})


def _seeded(seed, *args, dtype=torch.float64, **kwargs):
    torch.manual_seed(seed)
    return bt.Heads(*args, **kwargs).to(dtype)


# ------------------------------------------------------------------------------------
# The package: torch only where bfa.torch is imported, its names bfa.torch's own
# ------------------------------------------------------------------------------------


def test_import_bfa_does_not_import_torch():
    code = "import sys, bfa; assert 'torch' not in sys.modules, 'import bfa imported torch'"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_pickles_name_the_classes_by_bfa_torch():
    """A pickle (torch.save of a whole module, say) stores a class by its __module__: it is
    bfa.torch for every public class, whichever of the package's files defines it."""
    h = _seeded(1, 4, 2, None, (3,), (2,))
    parts = bt.AuxLoss(torch.tensor(1.0), torch.tensor(2.0), torch.tensor(3.0))
    for obj, cls in ((h, "Heads"), (parts, "AuxLoss")):
        data = pickle.dumps(obj, protocol=2)
        classes = {str(arg) for op, arg, _ in pickletools.genops(data) if op.name == "GLOBAL"}
        assert f"bfa.torch {cls}" in classes
        assert not any(c.startswith("bfa.torch.") for c in classes), classes
    again = pickle.loads(pickle.dumps(h))
    assert type(again) is bt.Heads
    assert all(torch.equal(v, again.state_dict()[k]) for k, v in h.state_dict().items())
    for name in bt.__all__:
        obj = getattr(bt, name)
        if callable(obj):
            assert obj.__module__ == "bfa.torch", name


# ------------------------------------------------------------------------------------
# The module's form: state_dict names and shapes as the C++ loader reads them
# ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "intra_hidden,inter_hidden", [((256,), (64,)), ((), ()), ((7, 5, 3), (4,))]
)
def test_state_dict_names_and_shapes(intra_hidden, inter_hidden):
    h = bt.Heads(12, 3, intra_hidden=intra_hidden, inter_hidden=inter_hidden)
    widths_i = [12, *intra_hidden, 1]
    widths_e = [36, *inter_hidden, 3]
    expected = {}
    for prefix, widths in (("intra", widths_i), ("inter", widths_e)):
        for k in range(len(widths) - 1):
            expected[f"{prefix}.{2 * k}.weight"] = [widths[k + 1], widths[k]]
            expected[f"{prefix}.{2 * k}.bias"] = [widths[k + 1]]
    got = {k: list(v.shape) for k, v in h.state_dict().items()}
    assert got == expected
    assert isinstance(h.intra, torch.nn.Sequential) and isinstance(h.inter, torch.nn.Sequential)
    assert (h.token_dim, h.num_views, h.summary_dim) == (12, 3, 12)
    assert bt.Heads(12, 2, summary_dim=5).summary_dim == 5


def test_activation_modules():
    for name, cls, approx in [
        ("relu", torch.nn.ReLU, None),
        ("gelu", torch.nn.GELU, "none"),
        ("gelu_tanh", torch.nn.GELU, "tanh"),
        ("gelu-tanh", torch.nn.GELU, "tanh"),
        ("silu", torch.nn.SiLU, None),
    ]:
        h = bt.Heads(4, 2, activation=name)
        assert type(h.intra[1]) is cls and type(h.inter[1]) is cls
        if approx is not None:
            assert h.intra[1].approximate == approx


# ------------------------------------------------------------------------------------
# Forward against the C++ heads (the CLI prints S_intra and S_inter in double)
# ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "activation,intra_hidden,inter_hidden,with_cls",
    [
        ("gelu", (16,), (8,), False),
        ("relu", (), (), False),
        ("gelu_tanh", (9, 6), (5, 4), True),
        ("silu", (11, 7, 3), (6,), True),
    ],
)
def test_forward_equals_cli_scores(tmp_path, activation, intra_hidden, inter_hidden, with_cls):
    _cli()  # skips when the CLI is not built
    dc = 5 if with_cls else None
    h = _seeded(1, 8, 3, dc, intra_hidden, inter_hidden, activation)
    g = torch.Generator().manual_seed(2)
    tokens = torch.randn(N, 8, generator=g, dtype=torch.float64)
    cls = torch.randn(3, 5, generator=g, dtype=torch.float64) if with_cls else None
    bt.save_heads(h, tmp_path / "h.safetensors")
    _write_tokens(tmp_path / "t.safetensors", LAYOUT, tokens, cls)
    j = _run_cli("prune", "--weights", str(tmp_path / "h.safetensors"), "--tokens", str(tmp_path / "t.safetensors"))
    with torch.no_grad():
        si, se = h(tokens, LAYOUT, cls)
    ref_i = torch.tensor([x for view in j["intra"] for x in view], dtype=torch.float64)
    ref_e = torch.tensor(j["inter"], dtype=torch.float64)
    assert (si - ref_i).abs().max().item() <= 1e-12
    assert (se - ref_e).abs().max().item() <= 1e-12


def test_forward_batch_is_per_observation():
    h = _seeded(3, 6, 3, None, (5,), (4,), "gelu")
    t = torch.randn(4, N, 6, dtype=torch.float64)
    si, se = h(t, LAYOUT)
    assert si.shape == (4, N) and se.shape == (4, 3)
    for b in range(4):
        sb, eb = h(t[b], LAYOUT)
        assert torch.allclose(si[b], sb, rtol=0, atol=1e-15)
        assert torch.allclose(se[b], eb, rtol=0, atol=1e-15)
    zi, ze = h(t, LAYOUT, logits=True)
    assert torch.allclose(torch.sigmoid(zi), si, rtol=0, atol=0)


def test_forward_mean_summaries_by_hand():
    """Without cls the inter head reads the per-view token means [c_0, c_1, c_2]."""
    h = _seeded(4, 6, 3, None, (), (), "relu")
    t = torch.randn(N, 6, dtype=torch.float64)
    _, ze = h(t, LAYOUT, logits=True)
    c = torch.cat([t[0:6].mean(0), t[6:15].mean(0), t[15:19].mean(0)])
    assert torch.allclose(ze, h.inter[0].weight @ c + h.inter[0].bias, rtol=0, atol=1e-14)


# ------------------------------------------------------------------------------------
# The auxiliary loss
# ------------------------------------------------------------------------------------


def _bce(z, y):
    return max(z, 0.0) - z * y + math.log1p(math.exp(-abs(z)))


def test_aux_loss_by_hand():
    """The auxiliary loss (docs/training.md) term by term, in plain Python floats, for a
    batch of 2 with soft labels."""
    h = _seeded(5, 4, 3, None, (3,), (), "silu")
    t = torch.randn(2, N, 4, dtype=torch.float64)
    y = torch.rand(2, N, dtype=torch.float64)
    yv = torch.tensor([[1.0, 0.0, 0.25], [0.0, 1.0, 1.0]], dtype=torch.float64)
    with torch.no_grad():
        zi, ze = h(t, LAYOUT, logits=True)
    li = sum(_bce(zi[b, n].item(), y[b, n].item()) for b in range(2) for n in range(N)) / 2
    le = sum(_bce(ze[b, v].item(), yv[b, v].item()) for b in range(2) for v in range(3)) / 6
    got = bt.aux_loss(h, t, y, yv, LAYOUT, lambda_inter=0.3, lambda_intra=0.02, return_parts=True)
    assert got.intra.item() == pytest.approx(li, rel=1e-13)
    assert got.inter.item() == pytest.approx(le, rel=1e-13)
    assert got.loss.item() == pytest.approx(0.3 * le + 0.02 * li, rel=1e-13)
    plain = bt.aux_loss(h, t, y, yv, LAYOUT, None, 0.3, 0.02)
    assert plain.dim() == 0 and plain.item() == got.loss.item()


def test_aux_loss_float32_heads_accumulate_in_double():
    h = _seeded(6, 4, 3, None, (3,), (), "gelu", dtype=torch.float32)
    t = torch.randn(N, 4)
    y = (torch.rand(N) > 0.5).float()
    yv = torch.tensor([1.0, 0.0, 1.0])
    loss = bt.aux_loss(h, t, y, yv, LAYOUT)
    assert loss.dtype == torch.float32
    # bool and integer labels are accepted as 0/1
    assert bt.aux_loss(h, t, y.bool(), yv.long(), LAYOUT).item() == loss.item()
    loss.backward()
    assert all(p.grad is not None and p.grad.dtype == torch.float32 for p in h.parameters())


# ------------------------------------------------------------------------------------
# Files
# ------------------------------------------------------------------------------------


def test_save_load_round_trip(tmp_path):
    for dtype in (torch.float32, torch.float64, torch.float16, torch.bfloat16):
        h = _seeded(7, 6, 2, 3, (5, 4), (3,), "gelu_tanh", dtype=dtype)
        bt.save_heads(h, tmp_path / "h.safetensors")
        back = bt.load_heads(tmp_path / "h.safetensors")
        assert back.activation == "gelu_tanh"
        assert list(back.state_dict()) == list(h.state_dict())
        for k, v in h.state_dict().items():
            assert back.state_dict()[k].dtype == dtype and torch.equal(back.state_dict()[k], v)
    # stored in another dtype
    h = _seeded(7, 6, 2, None, (5,), (3,), "relu")
    bt.save_heads(h, tmp_path / "h32.safetensors", dtype=torch.float32)
    back = bt.load_heads(tmp_path / "h32.safetensors")
    assert all(v.dtype == torch.float32 for v in back.state_dict().values())
    # header: 8-byte length, JSON padded to a multiple of 8, activation metadata
    raw = (tmp_path / "h32.safetensors").read_bytes()
    length = int.from_bytes(raw[:8], "little")
    assert length % 8 == 0
    header = json.loads(raw[8 : 8 + length])
    assert header["__metadata__"] == {"activation": "relu"}
    assert header["intra.0.weight"] == {"dtype": "F32", "shape": [5, 6], "data_offsets": [0, 120]}


def test_custom_module_with_dropout_and_no_bias(tmp_path):
    """A policy's own module: Dropout shifts the indices, bias=False layers read as zeros."""

    class Custom(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.intra = torch.nn.Sequential(
                torch.nn.Linear(6, 5), torch.nn.SiLU(), torch.nn.Dropout(0.1), torch.nn.Linear(5, 1, bias=False)
            )
            self.inter = torch.nn.Sequential(torch.nn.Linear(12, 2))

    torch.manual_seed(8)
    m = Custom().double().eval()
    bt.save_heads(m, tmp_path / "c.safetensors")
    back = bt.load_heads(tmp_path / "c.safetensors")
    assert list(back.state_dict()) == list(m.state_dict()) == ["intra.0.weight", "intra.0.bias", "intra.3.weight", "inter.0.weight", "inter.0.bias"]
    t = torch.randn(7, 6, dtype=torch.float64)
    with torch.no_grad():
        ref = m.intra(t).squeeze(-1)
        assert torch.equal(back(t, [(1, 3), (2, 2)], logits=True)[0], ref)
        assert torch.equal(bt.Heads.forward(m, t, [(1, 3), (2, 2)], logits=True)[0], ref)


def test_cli_reads_saved_heads_in_every_dtype(tmp_path):
    _cli()
    h = _seeded(9, 4, 2, None, (3,), (2,), "silu")
    for dtype in ("F32", "F16", "BF16", "F64"):
        bt.save_heads(h, tmp_path / "h.safetensors", dtype=dtype)
        info = _run_cli("inspect", "--json", str(tmp_path / "h.safetensors"))
        assert info["metadata"] == {"activation": "silu"}
        assert {t["dtype"] for t in info["tensors"]} == {dtype}


# ------------------------------------------------------------------------------------
# Errors: every bad input raises a clear ValueError/TypeError where it enters
# ------------------------------------------------------------------------------------


def _inputs():
    h = _seeded(10, 4, 3, None, (3,), (2,), "gelu")
    t = torch.randn(N, 4, dtype=torch.float64)
    y = torch.zeros(N, dtype=torch.float64)
    yv = torch.ones(3, dtype=torch.float64)
    return h, t, y, yv


@pytest.mark.parametrize(
    "make,error,match",
    [
        (lambda: bt.Heads(0, 3), ValueError, "token_dim=0 must be >= 1"),
        (lambda: bt.Heads(4.0, 3), TypeError, "token_dim must be an int, got float"),
        (lambda: bt.Heads(4, True), TypeError, "views must be an int, got bool"),
        (lambda: bt.Heads(4, 3, summary_dim=-1), ValueError, "summary_dim=-1"),
        (lambda: bt.Heads(4, 3, intra_hidden=(8, 0)), ValueError, r"intra_hidden\[1\]=0"),
        (lambda: bt.Heads(4, 3, inter_hidden=64), TypeError, "inter_hidden must be a sequence"),
        (lambda: bt.Heads(4, 3, activation="tanh"), ValueError, "activation 'tanh' is unknown"),
        (lambda: bt.Heads(4, 3, activation=None), TypeError, "activation must be a str"),
    ],
)
def test_construction_errors(make, error, match):
    with pytest.raises(error, match=match):
        make()


@pytest.mark.parametrize(
    "call,error,match",
    [
        (lambda h, t, y, yv: h(t.numpy(), LAYOUT), TypeError, "tokens must be a torch.Tensor, got ndarray"),
        (lambda h, t, y, yv: h(t.long(), LAYOUT), TypeError, "tokens must hold floating-point numbers, got torch.int64"),
        (lambda h, t, y, yv: h(t[0], LAYOUT), ValueError, r"tokens must be \[N, D\] or \[B, N, D\], got shape \[4\]"),
        (lambda h, t, y, yv: h(t[:, :3], LAYOUT), ValueError, "tokens have D=3 but the intra head expects 4"),
        (lambda h, t, y, yv: h(t[:18], LAYOUT), ValueError, "tokens have N=18 rows but the layout has N=19"),
        (lambda h, t, y, yv: h(t, LAYOUT[:2]), ValueError, "the inter head has 3 outputs but the layout has V=2"),
        (lambda h, t, y, yv: h(t), ValueError, "layout is needed"),
        (lambda h, t, y, yv: h(t, "2x3"), TypeError, "layout must be a bfa.ViewLayout or a sequence"),
        (lambda h, t, y, yv: h(t, [(2, 3), (3, 3), (0, 4)]), ValueError, r"layout\[2\] H=0 must be >= 1"),
        (lambda h, t, y, yv: h(t, [(2, 3), (3, 3), 4]), TypeError, r"layout\[2\] must be a grid"),
        (lambda h, t, y, yv: h(t, LAYOUT, torch.zeros(3, 5, dtype=torch.float64)), ValueError, r"cls must be \[3, 4\]"),
        (lambda h, t, y, yv: h(torch.empty(N, 4, dtype=torch.float64, device="meta"), LAYOUT), ValueError, "tokens are on meta but the heads are on cpu"),
        (lambda h, t, y, yv: bt.aux_loss(h, t, y[:5], yv, LAYOUT), ValueError, r"patch_labels must be \[19\] \(one per token\) but has shape \[5\]"),
        (lambda h, t, y, yv: bt.aux_loss(h, t, y, yv[None], LAYOUT), ValueError, r"view_labels must be \[3\]"),
        (lambda h, t, y, yv: bt.aux_loss(h, t, y + 2, yv, LAYOUT), ValueError, "patch_labels has entry 0 = 2.0 but labels must lie in"),
        (lambda h, t, y, yv: bt.aux_loss(h, t, y, yv * math.nan, LAYOUT), ValueError, "view_labels has entry 0 = nan"),
        (lambda h, t, y, yv: bt.aux_loss(h, t, y.tolist(), yv, LAYOUT), TypeError, "patch_labels must be a torch.Tensor, got list"),
        (lambda h, t, y, yv: bt.aux_loss(h, t, y, yv, LAYOUT, lambda_inter=-1), ValueError, "lambda_inter=-1.0 must be finite and >= 0"),
        (lambda h, t, y, yv: bt.aux_loss(h, t, y, yv, LAYOUT, lambda_intra=math.inf), ValueError, "lambda_intra=inf"),
        (lambda h, t, y, yv: bt.aux_loss(h, t, y, yv, LAYOUT, lambda_intra="0.1"), TypeError, "lambda_intra must be a real number"),
        (lambda h, t, y, yv: bt.aux_loss(h.intra, t, y, yv, LAYOUT), TypeError, "has no 'intra' member"),
        (lambda h, t, y, yv: bt.aux_loss(object(), t, y, yv, LAYOUT), TypeError, "heads must be a torch.nn.Module"),
        (lambda h, t, y, yv: bt.aux_loss(h, torch.zeros(0, N, 4), torch.zeros(0, N), torch.zeros(0, 3), LAYOUT), ValueError, "B=0"),
    ],
)
def test_input_errors(call, error, match):
    with pytest.raises(error, match=match):
        call(*_inputs())


def test_cls_needed_for_summary_dim():
    h = bt.Heads(4, 3, summary_dim=5)
    with pytest.raises(ValueError, match=r"D_c=5 per view but without cls"):
        h(torch.zeros(N, 4), LAYOUT)


@pytest.mark.parametrize(
    "seq,match",
    [
        (lambda: torch.nn.Sequential(torch.nn.Linear(4, 3), torch.nn.Linear(3, 1)), "no activation between them"),
        (lambda: torch.nn.Sequential(torch.nn.Linear(4, 3), torch.nn.Tanh(), torch.nn.Linear(3, 1)), "intra.1 is a Tanh, which bfa does not compute"),
        (lambda: torch.nn.Sequential(torch.nn.Linear(4, 3), torch.nn.ReLU(), torch.nn.SiLU(), torch.nn.Linear(3, 1)), "second activation"),
        (lambda: torch.nn.Sequential(torch.nn.ReLU(), torch.nn.Linear(4, 1)), "before the first Linear"),
        (lambda: torch.nn.Sequential(torch.nn.Linear(4, 1), torch.nn.Sigmoid()), "Sigmoid, which bfa does not compute"),
        (lambda: torch.nn.Sequential(torch.nn.Linear(4, 1), torch.nn.ReLU()), "after the last Linear"),
        (lambda: torch.nn.Sequential(torch.nn.Linear(4, 2)), "the intra head has 2 outputs but must have 1"),
        (lambda: torch.nn.Sequential(), "has no Linear layer"),
        (lambda: torch.nn.Sequential(torch.nn.Linear(4, 3), torch.nn.GELU(), torch.nn.Linear(3, 1)), "intra uses gelu but the inter head silu|the intra head uses gelu but the inter head silu"),
    ],
)
def test_save_refuses_what_bfa_cannot_compute(tmp_path, seq, match):
    h = bt.Heads(4, 2, activation="silu")
    h.intra = seq()
    with pytest.raises(ValueError, match=match):
        bt.save_heads(h, tmp_path / "x.safetensors")
    assert not (tmp_path / "x.safetensors").exists()


def test_save_and_load_errors(tmp_path):
    h = bt.Heads(4, 2, intra_hidden=(3,), inter_hidden=(2,))
    with pytest.raises(TypeError, match="heads.intra must be a torch.nn.Sequential, got Linear"):
        m = bt.Heads(4, 2)
        m.intra = torch.nn.Linear(4, 1)
        bt.save_heads(m, tmp_path / "x.safetensors")
    with torch.no_grad():
        h.inter[0].bias[1] = math.nan
    with pytest.raises(ValueError, match=r"inter.0.bias holds a NaN or Inf"):
        bt.save_heads(h, tmp_path / "x.safetensors")
    with pytest.raises(ValueError, match="dtype 'F8' is not one bfa stores"):
        bt.save_heads(bt.Heads(4, 2), tmp_path / "x.safetensors", dtype="F8")
    with pytest.raises(ValueError, match="is not one bfa stores"):
        bt.save_heads(bt.Heads(4, 2), tmp_path / "x.safetensors", dtype=torch.int32)
    with pytest.raises(TypeError, match="path must be a str"):
        bt.save_heads(bt.Heads(4, 2), 3)
    with pytest.raises(OSError):
        bt.save_heads(bt.Heads(4, 2), tmp_path / "missing-dir" / "x.safetensors")
    with pytest.raises(OSError):
        bt.load_heads(tmp_path / "absent.safetensors")
    good = tmp_path / "good.safetensors"
    bt.save_heads(bt.Heads(4, 2), good)
    raw = good.read_bytes()
    length = int.from_bytes(raw[:8], "little")
    cases = {
        "short": (raw[:5], "at least 8"),
        "length": ((10**9).to_bytes(8, "little") + raw[8:], "header length"),
        "text": (b"# episode frame view kind x0 y0 x1 y1\n", r"not a safetensors file: .* give 7237130022902112291, more than the file's 38 bytes"),
        "json": (raw[:8] + b"\xff" + raw[9:], "not UTF-8 JSON"),
        "object": (raw[:8] + b"[" + raw[9:], "not UTF-8 JSON|not a JSON object"),
        "truncated": (raw[:-4], "data section"),
        "trailing": (raw + b"\0\0", "data section"),
        "activation": (raw.replace(b'"gelu"', b'"tanh"'), "metadata activation: activation 'tanh' is unknown"),
        "no inter": (raw.replace(b'"inter.', b'"other.'), "the inter head is missing"),
        "bad name": (raw.replace(b'"intra.0.weight"', b'"intra.x.weight"'), r"'intra.x.weight' is not of the form"),
        "dtype": (raw.replace(b'"F32"', b'"I32"', 1), "dtype 'I32'"),
    }
    assert length % 8 == 0
    for name, (data, match) in cases.items():
        p = tmp_path / f"{name.replace(' ', '_')}.safetensors"
        p.write_bytes(data)
        with pytest.raises(ValueError, match=match) as e:
            bt.load_heads(p)
        assert str(p) in str(e.value), name


# ------------------------------------------------------------------------------------
# Against the compiled module: bfa.Heads.score, bfa.aux_loss (train.hpp), bfa.Pruner
# ------------------------------------------------------------------------------------


@pytest.fixture
def core():
    import bfa

    if not hasattr(bfa, "Pruner"):
        pytest.skip("bfa's compiled module is not built")
    return bfa


CONFIGS = [
    # activation, intra_hidden, inter_hidden, with_cls
    ("gelu", (16,), (8,), False),
    ("relu", (), (), True),
    ("gelu_tanh", (9, 6), (5, 4), False),
    ("silu", (11, 7, 3), (6,), True),
]


@pytest.mark.parametrize("activation,intra_hidden,inter_hidden,with_cls", CONFIGS)
def test_forward_equals_bfa_heads_score(core, activation, intra_hidden, inter_hidden, with_cls):
    h = _seeded(11, 8, 3, 5 if with_cls else None, intra_hidden, inter_hidden, activation)
    g = torch.Generator().manual_seed(12)
    tokens = torch.randn(N, 8, generator=g, dtype=torch.float64)
    cls = torch.randn(3, 5, generator=g, dtype=torch.float64) if with_cls else None
    ref_i, ref_e = bt.to_bfa_heads(h).score(core.ViewLayout(LAYOUT), tokens, cls)
    with torch.no_grad():
        si, se = h(tokens, core.ViewLayout(LAYOUT), cls)
    assert (si - torch.from_numpy(ref_i)).abs().max().item() <= 1e-12
    assert (se - torch.from_numpy(ref_e)).abs().max().item() <= 1e-12


def _close(a, b, tol=1e-9):
    a, b = torch.as_tensor(a, dtype=torch.float64), torch.as_tensor(b, dtype=torch.float64)
    assert a.shape == b.shape
    scale = max(1.0, b.abs().max().item()) if b.numel() else 1.0
    assert (a - b).abs().max().item() <= tol * scale if a.numel() else True


@pytest.mark.parametrize("activation,intra_hidden,inter_hidden,with_cls", CONFIGS)
@pytest.mark.parametrize("batch", [None, 3])
def test_aux_loss_equals_train_hpp(core, activation, intra_hidden, inter_hidden, with_cls, batch):
    """Value and every gradient (heads, tokens, cls) equal the C++ trainer's, in double."""
    h = _seeded(13, 8, 3, 5 if with_cls else None, intra_hidden, inter_hidden, activation)
    g = torch.Generator().manual_seed(14)
    lead = () if batch is None else (batch,)
    tokens = torch.randn(*lead, N, 8, generator=g, dtype=torch.float64, requires_grad=True)
    cls = torch.randn(*lead, 3, 5, generator=g, dtype=torch.float64, requires_grad=True) if with_cls else None
    y = (torch.rand(*lead, N, generator=g) > 0.6).double()
    y[..., 0] = 0.3  # a soft label
    yv = (torch.rand(*lead, 3, generator=g) > 0.5).double()
    parts = bt.aux_loss(h, tokens, y, yv, LAYOUT, cls, 0.25, 0.05, return_parts=True)
    parts.loss.backward()
    ref = core.aux_loss(
        bt.to_bfa_heads(h), tokens.detach(), y, yv, core.ViewLayout(LAYOUT),
        None if cls is None else cls.detach(), lambda_inter=0.25, lambda_intra=0.05,
    )
    _close(parts.loss.item(), ref.loss)
    _close(parts.intra.item(), ref.intra)
    _close(parts.inter.item(), ref.inter)
    params = dict(h.named_parameters())
    assert set(ref.grads) == set(params)
    for name, p in params.items():
        _close(p.grad, ref.grads[name])
    _close(tokens.grad, ref.d_tokens)
    if cls is not None:
        _close(cls.grad, ref.d_cls)


def test_aux_loss_fails_when_the_normalisation_is_wrong(core):
    """The comparison above can fail: a loss off by the batch normalisation is caught."""
    h = _seeded(15, 8, 3, None, (4,), (3,), "gelu")
    t = torch.randn(2, N, 8, dtype=torch.float64)
    y, yv = torch.zeros(2, N, dtype=torch.float64), torch.ones(2, 3, dtype=torch.float64)
    ref = core.aux_loss(bt.to_bfa_heads(h), t, y, yv, core.ViewLayout(LAYOUT))
    wrong = bt.aux_loss(h, t, y, yv, LAYOUT, return_parts=True)
    with pytest.raises(AssertionError):
        _close(wrong.intra.item() * 2, ref.intra)  # a sum over the batch instead of the mean
    with pytest.raises(AssertionError):
        _close(wrong.inter.item() * 3, ref.inter)  # a sum over views instead of the mean


def _task(seed, batch, d=8, layout=LAYOUT):
    """Tokens whose first channel says which patches matter, labels to match."""
    g = torch.Generator().manual_seed(seed)
    n = sum(h * w for h, w in layout)
    t = torch.randn(batch, n, d, generator=g)
    y = (t[..., 0] > 0.5).float()
    t[..., 1] += 2 * y
    yv = torch.ones(batch, len(layout))
    yv[:, 1] = 0.0
    return t, y, yv


def test_train_save_load_prune(core, tmp_path):
    """Heads trained a few steps with bfa.torch, saved, then loaded by the CLI and by
    bfa.Pruner: the same kept indices as bfa.torch.prune."""
    torch.manual_seed(16)
    h = bt.Heads(8, 3, intra_hidden=(16,), inter_hidden=(8,), activation="gelu")
    opt = torch.optim.Adam(h.parameters(), lr=1e-2)
    t, y, yv = _task(17, 8)
    losses = []
    for _ in range(20):
        opt.zero_grad()
        loss = bt.aux_loss(h, t, y, yv, LAYOUT)
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.7 * losses[0]
    path = tmp_path / "trained.safetensors"
    bt.save_heads(h, path)
    obs = t[0].double()
    layout = core.ViewLayout(LAYOUT)
    loaded = core.Heads.load(str(path))
    _, sel64 = core.Pruner(loaded, layout, precision="float64").prune(obs)
    mine64 = bt.prune(obs, h, LAYOUT, precision="float64")
    assert torch.equal(mine64.kept, torch.tensor(sel64.kept))
    assert torch.equal(mine64.tokens, obs[mine64.kept])
    # float32 end to end: the module's own path equals bfa.Pruner on the saved file
    _, sel32 = core.Pruner(loaded, layout).prune(t[0])
    mine32 = bt.prune(t[0], h, layout)
    assert mine32.kept.dtype == torch.int64
    assert torch.equal(mine32.kept, torch.tensor(sel32.kept))
    if os.environ.get("BFA_CLI"):
        _write_tokens(tmp_path / "obs.safetensors", LAYOUT, obs)
        j = _run_cli("prune", "--weights", str(path), "--tokens", str(tmp_path / "obs.safetensors"))
        assert j["kept"] == mine64.kept.tolist()
        assert j["K"] == len(mine64.kept)


def test_prune_cache_follows_the_weights(core):
    """prune converts the module once, and again after its weights change."""
    h = _seeded(18, 8, 3, None, (4,), (3,), "silu", dtype=torch.float32)
    layout = core.ViewLayout(LAYOUT)
    t, y, yv = _task(19, 2)
    first = bt._converted(h)
    assert bt._converted(h) is first
    bt.prune(t[0], h, layout)
    assert len(first[2]) == 1  # the configured pruner is kept
    bt.prune(t[1], h, layout)
    assert len(first[2]) == 1 and bt._converted(h) is first
    assert bt.to_bfa_heads(h) is not first[1]  # the caller's own object
    opt = torch.optim.SGD(h.parameters(), lr=5.0)
    bt.aux_loss(h, t, y, yv, LAYOUT).backward()
    opt.step()
    second = bt._converted(h)
    assert second is not first
    for name, value in second[1].to_tensors().items():
        assert torch.equal(torch.from_numpy(value), h.state_dict()[name].double()), name
    _, fresh = core.Pruner(bt.to_bfa_heads(h), layout).prune(t[0])
    assert torch.equal(bt.prune(t[0], h, layout).kept, torch.tensor(fresh.kept))
    h.load_state_dict(_seeded(20, 8, 3, None, (4,), (3,), "silu", dtype=torch.float32).state_dict())
    assert bt._converted(h) is not second


@pytest.mark.parametrize("with_cls", [False, True])
def test_adam_steps_equal_bfa_fit(core, with_cls):
    """torch.optim.Adam on bt.aux_loss walks the path of the C++ trainer (bfa.fit, Adam on
    the same full batch): same losses, same weights after 5 steps, in double."""
    h = _seeded(26, 8, 3, 5 if with_cls else None, (6, 4), (5,), "gelu")
    t, y, yv = _task(27, 4)
    t, y, yv = t.double(), y.double(), yv.double()
    yv[0, 2] = 0.0
    cls = torch.randn(4, 3, 5, dtype=torch.float64) if with_cls else None
    c = bt.to_bfa_heads(h)
    reports = core.fit(
        c,
        core.Dataset(core.ViewLayout(LAYOUT), t, y, yv, cls),
        core.TrainOptions(epochs=5, batch_size=4, learning_rate=0.02, shuffle=False, lambda_inter=0.5),
    )
    opt = torch.optim.Adam(h.parameters(), lr=0.02)
    losses = []
    for _ in range(5):
        opt.zero_grad()
        loss = bt.aux_loss(h, t, y, yv, LAYOUT, cls, lambda_inter=0.5)
        loss.backward()
        opt.step()
        losses.append(loss.item())
    for r, mine in zip(reports, losses):
        _close(mine, r.train_loss)
    assert losses[-1] < losses[0]
    fitted = c.to_tensors()
    for name, p in h.state_dict().items():
        _close(p, fitted[name])


def test_prune_batch_and_out(core):
    h = _seeded(21, 8, 3, 5, (6,), (4,), "relu", dtype=torch.float32)
    t, _, _ = _task(22, 3)
    cls = torch.randn(3, 3, 5)
    r = bt.prune(t, h, LAYOUT, cls, threads=2, beta=0.4)
    k = r.kept.shape[1]
    assert r.tokens.shape == (3, k, 8) and r.kept.shape == (3, k) and len(r.selection) == 3
    for b in range(3):
        one = bt.prune(t[b], h, LAYOUT, cls[b], beta=0.4)
        assert torch.equal(one.kept, r.kept[b])
        assert torch.equal(one.tokens, r.tokens[b])
        assert torch.equal(one.tokens, t[b][one.kept])
    out = torch.empty(k, 8)
    again = bt.prune(t[0], h, LAYOUT, cls[0], out=out, options=core.SelectionOptions(beta=0.4))
    assert again.tokens.data_ptr() == out.data_ptr()
    assert torch.equal(out, r.tokens[0])
    # tokens that require grad (an encoder's output) are pruned in place, not copied
    enc = t[0].clone().requires_grad_(True)
    assert core._bfa._array_info(enc.detach())["address"] == enc.data_ptr()
    assert torch.equal(bt.prune(enc, h, LAYOUT, cls[0], beta=0.4).kept, r.kept[0])
    # a strided view of the tokens (the first 8 columns of a wider buffer)
    wide = torch.zeros(N, 12)
    wide[:, :8] = t[0]
    strided = bt.prune(wide[:, :8], h, LAYOUT, cls[0], beta=0.4)
    assert torch.equal(strided.kept, r.kept[0])


def test_bf16_tokens(core):
    """bf16 tokens: converted exactly to the heads' dtype, as the C++ heads convert them."""
    h = _seeded(23, 8, 3, None, (6,), (4,), "gelu_tanh", dtype=torch.float32)
    t, y, yv = _task(24, 2)
    t16 = t.to(torch.bfloat16)
    with torch.no_grad():
        for a, b in zip(h(t16, LAYOUT), h(t16.float(), LAYOUT)):
            assert torch.equal(a, b)
    r16 = bt.prune(t16[0], h, LAYOUT)
    r32 = bt.prune(t16[0].float(), h, LAYOUT)
    assert r16.tokens.dtype == torch.bfloat16
    assert torch.equal(r16.kept, r32.kept)
    assert torch.equal(r16.tokens, t16[0][r16.kept])
    _, sel = core.Pruner(bt.to_bfa_heads(h), core.ViewLayout(LAYOUT)).prune(t16[0])
    assert torch.equal(r16.kept, torch.tensor(sel.kept))
    # the loss backpropagates into bf16 tokens (an encoder in bf16)
    t16.requires_grad_(True)
    loss = bt.aux_loss(h, t16, y, yv, LAYOUT)
    assert loss.dtype == torch.float32
    loss.backward()
    assert t16.grad is not None and t16.grad.dtype == torch.bfloat16


def test_prune_errors(core):
    h = _seeded(25, 8, 3, None, (6,), (4,), "gelu", dtype=torch.float32)
    t = torch.randn(N, 8)
    cases = [
        (lambda: bt.prune(t.numpy(), h, LAYOUT), TypeError, "tokens must be a torch.Tensor, got ndarray"),
        (lambda: bt.prune(torch.empty(N, 8, device="meta"), h, LAYOUT), ValueError, "tokens must be in CPU memory, got device meta"),
        (lambda: bt.prune(t[0], h, LAYOUT), ValueError, r"tokens must be \[N, D\] or \[B, N, D\]"),
        (lambda: bt.prune(t, h, LAYOUT, cls=[1.0]), TypeError, "cls must be a torch.Tensor or None"),
        (lambda: bt.prune(t, h, LAYOUT, gamma=1), TypeError, r"unexpected keyword arguments \['gamma'\]"),
        (lambda: bt.prune(t, h, LAYOUT, options=core.SelectionOptions(), beta=0.1), TypeError, "not both"),
        (lambda: bt.prune(t, h, LAYOUT, options={"beta": 0.1}), TypeError, "options must be a bfa.SelectionOptions"),
        (lambda: bt.prune(t, h, LAYOUT, threads=0), ValueError, "threads=0 must be >= 1"),
        (lambda: bt.prune(t, h, "3x16x16"), TypeError, "layout must be a bfa.ViewLayout or a sequence"),
        (lambda: bt.prune(t, torch.nn.Linear(8, 1), LAYOUT), TypeError, "has no 'intra' member"),
        (lambda: bt.prune(t, h, LAYOUT, beta=1.5), ValueError, "beta"),
        (lambda: bt.prune(t[:18], h, LAYOUT), ValueError, "18"),
        (lambda: bt.prune(t[:, :7], h, LAYOUT), ValueError, "D=7"),
        (lambda: bt.prune(t.long(), h, LAYOUT), TypeError, "int64"),
        (lambda: bt.prune(t, h, LAYOUT, out=torch.empty(3, 8)), ValueError, "out"),
    ]
    for call, error, match in cases:
        with pytest.raises(error, match=match):
            call()


def test_from_bfa_heads_round_trip(core):
    """Heads made (or fitted) by the compiled module become a module with the same scores."""
    ch = core.Heads.random(8, 3, 5, [7, 4], [6], "gelu_tanh", seed=3)
    m = bt.from_bfa_heads(ch)
    assert m.activation == "gelu_tanh" and (m.token_dim, m.num_views, m.summary_dim) == (8, 3, 5)
    assert all(p.dtype == torch.float64 for p in m.parameters())
    t, c = torch.randn(N, 8, dtype=torch.float64), torch.randn(3, 5, dtype=torch.float64)
    ri, re = ch.score(core.ViewLayout(LAYOUT), t, c)
    with torch.no_grad():
        si, se = m(t, LAYOUT, c)
    assert (si - torch.from_numpy(ri)).abs().max().item() <= 1e-12
    assert (se - torch.from_numpy(re)).abs().max().item() <= 1e-12
    assert bt.from_bfa_heads(ch, dtype=torch.float32).intra[0].weight.dtype == torch.float32
    with pytest.raises(TypeError, match="heads must be a bfa.Heads, got Heads"):
        bt.from_bfa_heads(m)


def test_prune_with_compiled_heads(core):
    ch = core.Heads.random(8, 3, None, [6], [4], "relu", seed=5)
    t = torch.randn(N, 8)
    _, sel = core.Pruner(ch, core.ViewLayout(LAYOUT), precision="float64").prune(t)
    r = bt.prune(t, ch, LAYOUT)  # a bfa.Heads is float64: Pruner<double> by default
    assert torch.equal(r.kept, torch.tensor(sel.kept))
    assert torch.equal(bt.prune(t, ch, LAYOUT).kept, r.kept)


@pytest.mark.parametrize("stored", ["F64", "F32", "BF16"])
def test_load_heads_reads_the_cpp_writer(core, tmp_path, stored):
    """A file from the C++ writer (bfa.Heads.save, as `bfa train` writes) loads as a module."""
    ch = core.Heads.random(6, 2, 4, [5, 3], [7], "silu", seed=9)
    path = tmp_path / "cpp.safetensors"
    ch.save(str(path), stored)
    m = bt.load_heads(path)
    assert m.activation == "silu"
    assert m.intra[0].weight.dtype == {"F64": torch.float64, "F32": torch.float32, "BF16": torch.bfloat16}[stored]
    back = core.Heads.load(str(path)).to_tensors()
    assert list(m.state_dict()) == list(back)
    for name, value in m.state_dict().items():
        assert torch.equal(value.double(), torch.from_numpy(back[name])), name
