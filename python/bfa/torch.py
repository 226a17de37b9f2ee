"""PyTorch side of bfa: the importance heads as an ``nn.Module``, their auxiliary loss,
their file, and pruning on torch tensors.

``import bfa.torch`` needs PyTorch; nothing else in bfa does. The pieces:

- :class:`Heads` -- Intra-IP and Inter-IP (docs/semantics.md) as a policy author adds them to a
  model: ``nn.Sequential`` members ``intra`` and ``inter`` whose ``state_dict()`` names and
  shapes are the ones the C++ loader, ``bfa.Heads.load`` and ``bfa prune --weights`` read
  (``intra.{k}.weight`` [out, in], ``intra.{k}.bias`` [out], ``inter.{k}...``, k the
  Sequential indices of the Linear layers).
- :func:`aux_loss` -- L_aux = λ1·L_inter + λ2·L_intra of include/bfa/train.hpp, written
  with torch operations so autograd differentiates it: a fine-tuning loop adds it to the
  policy loss and gets the value and the gradients of the C++ trainer.
- :func:`save_heads` / :func:`load_heads` -- the safetensors file of docs/file-formats.md, written and
  read here in plain Python (no third-party safetensors package is needed).
- :func:`prune` -- the C++ pruner on torch CPU tensors (through DLPack, no copy of the
  tokens), returning torch tensors.

The heads compute in the dtype of their parameters; tokens of another floating dtype
(bf16 from an encoder, say) are converted to it first, as the C++ heads convert each chunk
of rows to their Scalar.
"""

from __future__ import annotations

import json
import math
import numbers
import os
import struct
import tempfile
import weakref
from typing import Any, NamedTuple, Optional, Sequence, Tuple

import torch
import torch.nn.functional as F
from torch import nn

__all__ = [
    "ACTIVATIONS",
    "AuxLoss",
    "Heads",
    "Pruned",
    "aux_loss",
    "from_bfa_heads",
    "load_heads",
    "prune",
    "save_heads",
    "to_bfa_heads",
]

#: The activations bfa computes (docs/semantics.md), by the name its files store.
ACTIVATIONS = ("relu", "gelu", "gelu_tanh", "silu")


def _activation_module(name: str) -> nn.Module:
    if name == "relu":
        return nn.ReLU()
    if name == "gelu":
        return nn.GELU()  # exact erf form, x·Φ(x)
    if name == "gelu_tanh":
        return nn.GELU(approximate="tanh")
    if name == "silu":
        return nn.SiLU()
    raise AssertionError(name)


def _activation_name(module: nn.Module) -> Optional[str]:
    """bfa's name of an activation module, or None when it is not one bfa computes."""
    if type(module) is nn.ReLU:
        return "relu"
    if type(module) is nn.GELU:
        approximate = getattr(module, "approximate", "none")
        return {"none": "gelu", "tanh": "gelu_tanh"}.get(approximate)
    if type(module) is nn.SiLU:
        return "silu"
    return None


def _parse_activation(activation: Any) -> str:
    if not isinstance(activation, str):
        raise TypeError(
            f"activation must be a str ({', '.join(ACTIVATIONS)}), got {type(activation).__name__}"
        )
    name = "gelu_tanh" if activation == "gelu-tanh" else activation
    if name not in ACTIVATIONS:
        raise ValueError(
            f"activation '{activation}' is unknown ({', '.join(ACTIVATIONS)} are)"
        )
    return name


def _check_count(value: Any, what: str, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{what} must be an int, got {type(value).__name__}")
    if value < minimum:
        raise ValueError(f"{what}={value} must be >= {minimum}")
    return int(value)


def _check_widths(hidden: Any, what: str) -> Tuple[int, ...]:
    if isinstance(hidden, (str, bytes)) or not isinstance(hidden, Sequence):
        raise TypeError(f"{what} must be a sequence of ints (e.g. (256,)), got {type(hidden).__name__}")
    return tuple(_check_count(h, f"{what}[{i}]") for i, h in enumerate(hidden))


def _mlp(widths: Sequence[int], activation: str, **factory: Any) -> nn.Sequential:
    """Sequential(Linear, act, Linear, ..., Linear): Linear layers at indices 0, 2, 4, ..."""
    modules = []
    for k in range(len(widths) - 1):
        if k > 0:
            modules.append(_activation_module(activation))
        modules.append(nn.Linear(widths[k], widths[k + 1], **factory))
    return nn.Sequential(*modules)


class _MlpInfo(NamedTuple):
    linears: Tuple[Tuple[int, nn.Linear], ...]  # (Sequential index, layer), in order
    activation: Optional[str]  # None for a single layer


def _describe_mlp(seq: Any, prefix: str) -> _MlpInfo:
    """Checks that `seq` is an MLP of the form bfa computes and describes it.

    Linear layers with one activation of a bfa kind between consecutive ones, none before
    the first or after the last; Dropout and Identity modules may sit anywhere (they are
    the identity at inference, and only shift the Sequential indices, which the loader
    follows).
    """
    if not isinstance(seq, nn.Sequential):
        raise TypeError(f"heads.{prefix} must be a torch.nn.Sequential, got {type(seq).__name__}")
    linears = []
    activation = None
    pending = None  # activation seen since the last Linear
    for index, module in seq._modules.items():
        if module is None or isinstance(module, (nn.Identity, nn.Dropout)):
            continue
        if isinstance(module, nn.Linear):
            if linears and pending is None:
                raise ValueError(
                    f"{prefix}.{index} is a Linear that follows {prefix}.{linears[-1][0]} with no "
                    "activation between them (bfa puts one activation between consecutive layers)"
                )
            if linears and linears[-1][1].out_features != module.in_features:
                raise ValueError(
                    f"{prefix}.{index} reads {module.in_features} inputs but "
                    f"{prefix}.{linears[-1][0]} has {linears[-1][1].out_features} outputs"
                )
            linears.append((int(index), module))
            pending = None
            continue
        name = _activation_name(module)
        if name is None:
            raise ValueError(
                f"{prefix}.{index} is a {type(module).__name__}, which bfa does not compute "
                f"(an MLP of Linear layers with {', '.join(ACTIVATIONS)} between them)"
            )
        if not linears:
            raise ValueError(f"{prefix}.{index} is an activation before the first Linear layer")
        if pending is not None:
            raise ValueError(f"{prefix}.{index} is a second activation after {prefix}.{linears[-1][0]}")
        if activation is not None and name != activation:
            raise ValueError(
                f"{prefix}.{index} is {name} but an earlier activation is {activation} "
                "(one activation for all layers)"
            )
        activation = name
        pending = index
    if not linears:
        raise ValueError(f"heads.{prefix} has no Linear layer")
    if pending is not None:
        raise ValueError(
            f"{prefix}.{pending} is an activation after the last Linear layer (the head's "
            "output is the last layer's logits; bfa applies the sigmoid itself)"
        )
    return _MlpInfo(tuple(linears), activation)


class _HeadsInfo(NamedTuple):
    intra: _MlpInfo
    inter: _MlpInfo
    activation: str
    token_dim: int
    num_views: int
    summary_dim: int


def _describe(heads: Any) -> _HeadsInfo:
    """Checks a module with `intra` and `inter` members against docs/semantics.md and docs/file-formats.md."""
    if not isinstance(heads, nn.Module):
        raise TypeError(f"heads must be a torch.nn.Module (bfa.torch.Heads), got {type(heads).__name__}")
    for member in ("intra", "inter"):
        if not hasattr(heads, member):
            raise TypeError(
                f"heads ({type(heads).__name__}) has no '{member}' member; bfa reads a module "
                "with nn.Sequential members intra and inter (bfa.torch.Heads)"
            )
    intra = _describe_mlp(heads.intra, "intra")
    inter = _describe_mlp(heads.inter, "inter")
    acts = {a for a in (intra.activation, inter.activation) if a is not None}
    if len(acts) > 1:
        raise ValueError(
            f"the intra head uses {intra.activation} but the inter head {inter.activation}; "
            "a heads file stores one activation for both"
        )
    declared = getattr(heads, "activation", None)
    activation = acts.pop() if acts else (declared if declared in ACTIVATIONS else "gelu")
    d_out = intra.linears[-1][1].out_features
    if d_out != 1:
        raise ValueError(f"the intra head has {d_out} outputs but must have 1")
    views = inter.linears[-1][1].out_features
    width = inter.linears[0][1].in_features
    if width % views != 0:
        raise ValueError(
            f"the inter head has {width} inputs, which is not a multiple of its V={views} outputs"
        )
    return _HeadsInfo(intra, inter, activation, intra.linears[0][1].in_features, views, width // views)


class Heads(nn.Module):
    """Intra-IP and Inter-IP of BFA++ (docs/semantics.md), as a PyTorch module.

    ``intra``: D -> intra_hidden... -> 1, one logit per token row.
    ``inter``: V·D_c -> inter_hidden... -> V, one logit per view, on [c_0, ..., c_{V-1}].
    Both are ``nn.Sequential(Linear, act, Linear, ..., Linear)`` (Linear layers at indices
    0, 2, 4, ...), so ``state_dict()`` holds ``intra.0.weight`` [h, D], ``intra.0.bias`` [h],
    ..., exactly the names and shapes the C++ loader reads (docs/file-formats.md).

    Args:
        token_dim: D, the width of a token row.
        views: V, the number of camera views.
        summary_dim: D_c, the width of a view's summary vector (its CLS row); None (the
            default) means the summaries are per-view token means, D_c = D.
        intra_hidden: hidden widths of the intra head (any depth, () for one layer).
        inter_hidden: hidden widths of the inter head.
        activation: 'relu', 'gelu' (exact erf form), 'gelu_tanh' or 'silu', between
            consecutive layers of both heads.
        device, dtype: as for ``nn.Linear``.

    Initialisation is ``nn.Linear``'s (uniform in ±1/sqrt(in)).
    """

    def __init__(
        self,
        token_dim: int,
        views: int,
        summary_dim: Optional[int] = None,
        intra_hidden: Sequence[int] = (256,),
        inter_hidden: Sequence[int] = (64,),
        activation: str = "gelu",
        *,
        device: Any = None,
        dtype: Optional[torch.dtype] = None,
    ) -> None:
        super().__init__()
        d = _check_count(token_dim, "token_dim")
        v = _check_count(views, "views")
        dc = d if summary_dim is None else _check_count(summary_dim, "summary_dim")
        act = _parse_activation(activation)
        factory = {"device": device, "dtype": dtype}
        self.activation = act
        self.intra = _mlp([d, *_check_widths(intra_hidden, "intra_hidden"), 1], act, **factory)
        self.inter = _mlp([v * dc, *_check_widths(inter_hidden, "inter_hidden"), v], act, **factory)

    @property
    def token_dim(self) -> int:
        """D, the token width the intra head reads."""
        return _describe(self).token_dim

    @property
    def num_views(self) -> int:
        """V, the inter head's output count."""
        return _describe(self).num_views

    @property
    def summary_dim(self) -> int:
        """D_c = the inter head's input width / V."""
        return _describe(self).summary_dim

    def extra_repr(self) -> str:
        return f"activation={self.activation!r}"

    def forward(
        self,
        tokens: torch.Tensor,
        layout: Any = None,
        cls: Optional[torch.Tensor] = None,
        *,
        logits: bool = False,
    ) -> Tuple[torch.Tensor, torch.Tensor]:
        """Scores of one observation [N, D] or a batch [B, N, D] (docs/semantics.md).

        Args:
            tokens: [N, D] or [B, N, D], the V views stacked in raster order.
            layout: the views' grids: a ``bfa.ViewLayout`` or a sequence of (H_v, W_v);
                needed for the per-view means when ``cls`` is None, and checked against N.
            cls: [V, D_c] (or [B, V, D_c]) summary rows, or None for the per-view means
                of the tokens (D_c = D).
            logits: return the logits z instead of σ(z).

        Returns:
            (S_intra [N] or [B, N], S_inter [V] or [B, V]) -- as ``bfa.Heads`` scores them
            (or their logits).
        """
        zi, ze = _logits(self, _describe(self), tokens, layout, cls)
        if logits:
            return zi, ze
        return torch.sigmoid(zi), torch.sigmoid(ze)


# ---------------------------------------------------------------------------------------
# Inputs
# ---------------------------------------------------------------------------------------


def _view_sizes(layout: Any) -> Tuple[int, ...]:
    """N_v of every view, from a bfa.ViewLayout or a sequence of (H_v, W_v)."""
    if layout is None:
        raise ValueError("layout is needed (a bfa.ViewLayout or a sequence of (H_v, W_v) grids)")
    if not isinstance(layout, (list, tuple)) and hasattr(layout, "grids"):
        layout = layout.grids  # a bfa.ViewLayout: [(H_v, W_v), ...]
    return tuple(h * w for h, w in _view_grids(layout))


def _param_dtype(info: _HeadsInfo) -> torch.dtype:
    return info.intra.linears[0][1].weight.dtype


def _check_float_tensor(t: Any, what: str) -> torch.Tensor:
    if not isinstance(t, torch.Tensor):
        raise TypeError(f"{what} must be a torch.Tensor, got {type(t).__name__}")
    if not t.is_floating_point():
        raise TypeError(f"{what} must hold floating-point numbers, got {t.dtype}")
    return t


def _logits(
    heads: nn.Module, info: _HeadsInfo, tokens: Any, layout: Any, cls: Any
) -> Tuple[torch.Tensor, torch.Tensor]:
    tokens = _check_float_tensor(tokens, "tokens")
    if tokens.dim() not in (2, 3):
        raise ValueError(f"tokens must be [N, D] or [B, N, D], got shape {list(tokens.shape)}")
    n, d = tokens.shape[-2], tokens.shape[-1]
    if d != info.token_dim:
        raise ValueError(f"tokens have D={d} but the intra head expects {info.token_dim}")
    dtype = _param_dtype(info)
    device = info.intra.linears[0][1].weight.device
    if tokens.device != device:
        raise ValueError(f"tokens are on {tokens.device} but the heads are on {device}")
    x = tokens if tokens.dtype == dtype else tokens.to(dtype)
    sizes = None
    if layout is not None or cls is None:
        sizes = _view_sizes(layout)
        if len(sizes) != info.num_views:
            raise ValueError(
                f"the inter head has {info.num_views} outputs but the layout has V={len(sizes)} views"
            )
        if sum(sizes) != n:
            raise ValueError(f"tokens have N={n} rows but the layout has N={sum(sizes)}")
    if n == 0:
        raise ValueError("tokens have N=0 rows")
    if cls is None:
        if info.summary_dim != d:
            raise ValueError(
                f"the inter head reads D_c={info.summary_dim} per view but without cls the "
                f"summaries are token means of D={d} (pass cls [V, {info.summary_dim}])"
            )
        # c_v = (1/N_v) Σ_{n∈v} t_n, in the heads' dtype (docs/semantics.md).
        summaries = torch.stack([part.mean(dim=-2) for part in torch.split(x, sizes, dim=-2)], dim=-2)
    else:
        cls = _check_float_tensor(cls, "cls")
        expected = list(tokens.shape[:-2]) + [info.num_views, info.summary_dim]
        if list(cls.shape) != expected:
            raise ValueError(
                f"cls must be {expected} ([V, D_c] per observation) but has shape {list(cls.shape)}"
            )
        if cls.device != tokens.device:
            raise ValueError(f"cls is on {cls.device} but tokens are on {tokens.device}")
        summaries = cls if cls.dtype == dtype else cls.to(dtype)
    z_intra = heads.intra(x).squeeze(-1)
    z_inter = heads.inter(summaries.flatten(-2))
    return z_intra, z_inter


# ---------------------------------------------------------------------------------------
# The auxiliary loss
# ---------------------------------------------------------------------------------------


class AuxLoss(NamedTuple):
    """L_aux and its two parts, each a 0-dim tensor (means over the batch)."""

    loss: torch.Tensor  #: L_aux = λ1·inter + λ2·intra (the fields of bfa.aux_loss's result)
    intra: torch.Tensor  #: L_intra, a sum over the observation's N tokens
    inter: torch.Tensor  #: L_inter, a mean over its V views


def _check_lambda(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{what} must be a real number, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value) or value < 0.0:
        raise ValueError(f"{what}={value} must be finite and >= 0")
    return value


def _labels(labels: Any, shape: Sequence[int], device: torch.device, what: str, per: str) -> torch.Tensor:
    if not isinstance(labels, torch.Tensor):
        raise TypeError(f"{what} must be a torch.Tensor, got {type(labels).__name__}")
    if labels.is_complex():
        raise TypeError(f"{what} must hold real numbers, got {labels.dtype}")
    if list(labels.shape) != list(shape):
        raise ValueError(f"{what} must be {list(shape)} ({per}) but has shape {list(labels.shape)}")
    if labels.device != device:
        raise ValueError(f"{what} is on {labels.device} but tokens are on {device}")
    y = labels.detach().to(torch.float64)
    bad = ~((y >= 0) & (y <= 1))  # NaN fails both comparisons
    if bool(bad.any()):
        i = int(bad.flatten().nonzero()[0])
        raise ValueError(f"{what} has entry {i} = {float(y.flatten()[i])} but labels must lie in [0, 1]")
    return y


def aux_loss(
    heads: nn.Module,
    tokens: torch.Tensor,
    patch_labels: torch.Tensor,
    view_labels: torch.Tensor,
    layout: Any,
    cls: Optional[torch.Tensor] = None,
    lambda_inter: float = 0.1,
    lambda_intra: float = 0.1,
    *,
    return_parts: bool = False,
):
    """The auxiliary loss of BFA++ post-training, as include/bfa/train.hpp computes it.

    With logits z and targets y in [0, 1], BCE(z, y) = max(z, 0) − z·y + log(1 + e^{−|z|}):

        L_intra = Σ_v Σ_n BCE(z_intra[v,n], y_intra[v,n])    (a sum over the N tokens)
        L_inter = (1/V) Σ_v BCE(z_inter[v], y_inter[v])
        L_aux   = λ1·L_inter + λ2·L_intra

    and a batch [B, N, D] has loss (1/B) Σ_b L_aux(b). Differentiable: ``backward()`` gives
    the C++ trainer's gradients for every head parameter, and for the tokens and cls when
    they require grad (with mean summaries the tokens' gradient includes the path through
    the means, train.hpp's ``tokens_total``).

    Args:
        heads: a :class:`Heads` (or any module with such ``intra``/``inter`` members).
        tokens: [N, D] or [B, N, D], any floating dtype (converted to the heads' dtype).
        patch_labels: [N] or [B, N] targets in [0, 1] (0/1, bool or soft).
        view_labels: [V] or [B, V] targets in [0, 1].
        layout: the views' grids (``bfa.ViewLayout`` or a sequence of (H_v, W_v)).
        cls: [V, D_c] or [B, V, D_c] summary rows, or None for per-view token means.
        lambda_inter: λ1 (>= 0). lambda_intra: λ2 (>= 0).
        return_parts: return an :class:`AuxLoss` (loss, intra, inter) instead of L_aux.

    The sums are taken in float64 (as the C++ trainer accumulates them) and the result is
    returned in the heads' dtype (float32 for float16/bfloat16 heads).
    """
    info = _describe(heads)
    l_inter = _check_lambda(lambda_inter, "lambda_inter")
    l_intra = _check_lambda(lambda_intra, "lambda_intra")
    z_intra, z_inter = _logits(heads, info, tokens, layout, cls)
    batch = tokens.shape[0] if tokens.dim() == 3 else 1
    if batch == 0:
        raise ValueError("tokens hold a batch of B=0 observations")
    lead = list(tokens.shape[:-2])
    y_intra = _labels(patch_labels, lead + [tokens.shape[-2]], tokens.device, "patch_labels", "one per token")
    y_inter = _labels(view_labels, lead + [info.num_views], tokens.device, "view_labels", "one per view")
    out_dtype = torch.promote_types(z_intra.dtype, torch.float32)
    li = F.binary_cross_entropy_with_logits(z_intra.double(), y_intra, reduction="sum") / batch
    le = F.binary_cross_entropy_with_logits(z_inter.double(), y_inter, reduction="sum") / (
        batch * info.num_views
    )
    total = l_inter * le + l_intra * li
    if not return_parts:
        return total.to(out_dtype)
    return AuxLoss(total.to(out_dtype), li.to(out_dtype), le.to(out_dtype))


# ---------------------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------------------

_DTYPE_CODES = {
    torch.float32: "F32",
    torch.float64: "F64",
    torch.float16: "F16",
    torch.bfloat16: "BF16",
}
_CODE_DTYPES = {code: dtype for dtype, code in _DTYPE_CODES.items()}
_ELEMENT_SIZE = {"F32": 4, "F64": 8, "F16": 2, "BF16": 2}


def _tensor_bytes(t: torch.Tensor) -> bytes:
    """Row-major little-endian bytes of a CPU tensor."""
    t = t.detach().to("cpu").contiguous()
    if t.dtype == torch.bfloat16:
        return t.view(torch.int16).numpy().astype("<i2", copy=False).tobytes()
    code = {torch.float32: "<f4", torch.float64: "<f8", torch.float16: "<f2"}[t.dtype]
    return t.numpy().astype(code, copy=False).tobytes()


def _write_safetensors(path: Any, tensors: Sequence[Tuple[str, torch.Tensor]], metadata: dict) -> None:
    """Writes a safetensors file: u64 header length, JSON header (padded with spaces to a
    multiple of 8), then the tensors' bytes in the given order, tiling the data."""
    header: dict = {}
    if metadata:
        header["__metadata__"] = {str(k): str(v) for k, v in metadata.items()}
    blobs = []
    offset = 0
    for name, t in tensors:
        if name in header:
            raise ValueError(f"tensor name '{name}' appears twice")
        data = _tensor_bytes(t)
        header[name] = {
            "dtype": _DTYPE_CODES[t.dtype],
            "shape": list(t.shape),
            "data_offsets": [offset, offset + len(data)],
        }
        blobs.append(data)
        offset += len(data)
    text = json.dumps(header, separators=(",", ":")).encode("utf-8")
    text += b" " * (-len(text) % 8)
    tmp = None
    path = os.fsdecode(path)
    directory = os.path.dirname(os.path.abspath(path))
    try:
        fd, tmp = tempfile.mkstemp(prefix=".bfa-", suffix=".tmp", dir=directory)
        with os.fdopen(fd, "wb") as f:
            f.write(struct.pack("<Q", len(text)))
            f.write(text)
            for data in blobs:
                f.write(data)
        os.replace(tmp, path)
        tmp = None
    finally:
        if tmp is not None:
            os.unlink(tmp)


def _stored_dtype(dtype: Any) -> Optional[torch.dtype]:
    if dtype is None:
        return None
    if isinstance(dtype, str):
        lookup = {"F32": torch.float32, "F64": torch.float64, "F16": torch.float16, "BF16": torch.bfloat16,
                  "float32": torch.float32, "float64": torch.float64, "float16": torch.float16,
                  "bfloat16": torch.bfloat16}
        if dtype not in lookup:
            raise ValueError(f"dtype '{dtype}' is not one bfa stores (float32, float64, float16, bfloat16)")
        return lookup[dtype]
    if not isinstance(dtype, torch.dtype):
        raise TypeError(f"dtype must be a torch.dtype or None, got {type(dtype).__name__}")
    if dtype not in _DTYPE_CODES:
        raise ValueError(f"dtype {dtype} is not one bfa stores (float32, float64, float16, bfloat16)")
    return dtype


def _head_tensors(info: _HeadsInfo, dtype: Optional[torch.dtype]) -> list:
    out = []
    for prefix, mlp in (("intra", info.intra), ("inter", info.inter)):
        for index, layer in mlp.linears:
            for field in ("weight", "bias"):
                t = getattr(layer, field)
                if t is None:
                    continue  # Linear(bias=False): the loader reads zeros
                if t.dtype not in _DTYPE_CODES:
                    raise TypeError(f"{prefix}.{index}.{field} is {t.dtype}, which bfa does not store")
                t = t.detach()
                if dtype is not None:
                    t = t.to(dtype)
                if not bool(torch.isfinite(t).all()):
                    raise ValueError(f"{prefix}.{index}.{field} holds a NaN or Inf")
                out.append((f"{prefix}.{index}.{field}", t))
    return out


def save_heads(heads: nn.Module, path: Any, *, dtype: Any = None) -> None:
    """Writes the heads to a safetensors file that the C++ loader, ``bfa.Heads.load`` and
    ``bfa prune --weights`` read (docs/file-formats.md).

    Tensors ``intra.{k}.weight``/``bias`` and ``inter.{k}.weight``/``bias`` under their
    ``state_dict()`` names, ``__metadata__`` {"activation": ...}. ``torch.load_state_dict``
    of the same module reads the tensors back too (``load_heads``).

    Args:
        heads: a :class:`Heads`, or any module with ``nn.Sequential`` members ``intra``
            and ``inter`` of Linear layers and one bfa activation between them (Dropout and
            Identity modules are allowed).
        path: the file to write (replaced atomically).
        dtype: stored dtype (torch.float32, float64, float16, bfloat16, or 'F32'...);
            None keeps each parameter's dtype.
    Raises:
        TypeError/ValueError when the module is not of that form or holds NaN/Inf.
    """
    info = _describe(heads)
    stored = _stored_dtype(dtype)
    if not isinstance(path, (str, bytes, os.PathLike)):
        raise TypeError(f"path must be a str or os.PathLike, got {type(path).__name__}")
    _write_safetensors(path, _head_tensors(info, stored), {"activation": info.activation})


def _read_safetensors(path: Any) -> Tuple[dict, dict]:
    """Reads a safetensors file into {name: CPU tensor} and its metadata, checking the
    format rules of docs/file-formats.md that a reader needs (bounds, dtypes, shapes, tiling)."""
    name = os.fsdecode(path)
    with open(name, "rb") as f:
        raw = f.read()

    def bad(rule: str) -> ValueError:
        return ValueError(f"{name}: {rule}")

    if len(raw) < 8:
        raise bad(f"file has {len(raw)} bytes but a safetensors file has at least 8")
    (length,) = struct.unpack("<Q", raw[:8])
    if length > 100_000_000 or 8 + length > len(raw):
        # No JSON object after the length: text, an image or random bytes, not a truncated
        # or oversized safetensors header (the C++ reader's rule).
        if raw[8:9] != b"{":
            beyond = (f"more than the file's {len(raw)} bytes" if 8 + length > len(raw)
                      else "above the cap of 100000000")
            raise bad(f"not a safetensors file: its first 8 bytes, read as the header length, give "
                      f"{length}, {beyond}, and no JSON header ('{{') follows them")
        raise bad(f"header length {length} exceeds the file's {len(raw) - 8} bytes after the length")
    try:
        header = json.loads(raw[8 : 8 + length].decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as e:
        raise bad(f"header is not UTF-8 JSON ({e})") from None
    if not isinstance(header, dict):
        raise bad("header is not a JSON object")
    metadata = header.pop("__metadata__", {}) or {}
    if not isinstance(metadata, dict) or not all(isinstance(v, str) for v in metadata.values()):
        raise bad("__metadata__ is not an object of strings")
    data = memoryview(raw)[8 + length :]
    entries = []
    for tname, e in header.items():
        if not isinstance(e, dict) or set(e) != {"dtype", "shape", "data_offsets"}:
            raise bad(f"tensor '{tname}' needs exactly dtype, shape and data_offsets")
        code, shape, offsets = e["dtype"], e["shape"], e["data_offsets"]
        if code not in _CODE_DTYPES:
            raise bad(f"tensor '{tname}' has dtype {code!r}, not one bfa reads (F32, F64, F16, BF16)")
        ints = lambda xs: isinstance(xs, list) and all(type(x) is int and x >= 0 for x in xs)  # noqa: E731
        if not ints(shape) or not ints(offsets) or len(offsets) != 2 or offsets[0] > offsets[1]:
            raise bad(f"tensor '{tname}' has a malformed shape or data_offsets")
        if math.prod(shape) * _ELEMENT_SIZE[code] != offsets[1] - offsets[0]:
            raise bad(f"tensor '{tname}' of shape {shape} and dtype {code} does not fill data_offsets {offsets}")
        entries.append((offsets[0], offsets[1], tname, code, shape))
    entries.sort()
    end = 0
    tensors = {}
    for begin, stop, tname, code, shape in entries:
        if begin != end:
            raise bad(f"tensor '{tname}' starts at byte {begin} but the previous one ends at {end}")
        if stop > len(data):
            raise bad(f"tensor '{tname}' ends at byte {stop} beyond the data section of {len(data)} bytes")
        end = stop
        buf = bytearray(data[begin:stop])
        t = torch.frombuffer(buf, dtype=_CODE_DTYPES[code]) if buf else torch.empty(0, dtype=_CODE_DTYPES[code])
        tensors[tname] = t.reshape(shape)
    if end != len(data):
        raise bad(f"the tensors end at byte {end} of a data section of {len(data)} bytes")
    return tensors, metadata


def _read_mlp(tensors: dict, prefix: str, activation: str, name: str, dtype: Any) -> nn.Sequential:
    layers = {}
    for tname, t in tensors.items():
        if not tname.startswith(prefix + "."):
            continue
        index, _, field = tname[len(prefix) + 1 :].partition(".")
        if not index.isdigit() or field not in ("weight", "bias"):
            raise ValueError(f"{name}: tensor '{tname}' is not of the form {prefix}.{{k}}.weight or .bias")
        layers.setdefault(int(index), {})[field] = t
    if not layers:
        raise ValueError(f"{name}: has no {prefix}.{{k}}.weight tensor (the {prefix} head is missing)")
    modules: list = []
    previous = None
    for k in sorted(layers):
        fields = layers[k]
        if "weight" not in fields:
            raise ValueError(f"{name}: has {prefix}.{k}.bias but no {prefix}.{k}.weight")
        w = fields["weight"]
        if w.dim() != 2 or min(w.shape) < 1:
            raise ValueError(f"{name}: tensor '{prefix}.{k}.weight' has shape {list(w.shape)} but must be [out, in]")
        if previous is not None and w.shape[1] != previous:
            raise ValueError(
                f"{name}: tensor '{prefix}.{k}.weight' has shape {list(w.shape)} but the layer "
                f"before has {previous} outputs"
            )
        b = fields.get("bias")
        if b is not None and list(b.shape) != [w.shape[0]]:
            raise ValueError(f"{name}: tensor '{prefix}.{k}.bias' has shape {list(b.shape)} but must be [{w.shape[0]}]")
        # Pad to index k: the activation first, then identities (a Dropout's place, say).
        if modules:
            modules.append(_activation_module(activation))
        while len(modules) < k:
            modules.append(nn.Identity())
        layer = nn.Linear(w.shape[1], w.shape[0], bias=b is not None, dtype=dtype or w.dtype)
        with torch.no_grad():
            layer.weight.copy_(w)
            if b is not None:
                layer.bias.copy_(b)
        modules.append(layer)
        previous = w.shape[0]
    return nn.Sequential(*modules)


def load_heads(path: Any, *, dtype: Optional[torch.dtype] = None) -> Heads:
    """Reads a heads file (docs/file-formats.md; from :func:`save_heads`, ``bfa train`` or the C++
    ``save_heads``) into a :class:`Heads` with the file's layer indices, so that
    ``state_dict()`` names are the file's. dtype: the parameters' dtype (default: the
    file's). Raises OSError when the file cannot be read, ValueError naming the path when
    it breaks the format or is not a heads file."""
    dtype = _stored_dtype(dtype)
    tensors, metadata = _read_safetensors(path)
    name = os.fsdecode(path)
    try:
        activation = _parse_activation(metadata.get("activation", "gelu"))
    except ValueError as e:
        raise ValueError(f"{name}: metadata activation: {e}") from None
    return _heads_from_tensors(tensors, activation, name, dtype)


def _heads_from_tensors(tensors: dict, activation: str, name: str, dtype: Optional[torch.dtype]) -> Heads:
    heads = Heads.__new__(Heads)
    nn.Module.__init__(heads)
    heads.activation = activation
    heads.intra = _read_mlp(tensors, "intra", activation, name, dtype)
    heads.inter = _read_mlp(tensors, "inter", activation, name, dtype)
    try:
        _describe(heads)
    except ValueError as e:
        raise ValueError(f"{name}: {e}") from None
    for p in heads.parameters():
        if not bool(torch.isfinite(p).all()):
            raise ValueError(f"{name}: a weight or bias holds a NaN or Inf")
    return heads


def from_bfa_heads(heads: Any, *, dtype: Optional[torch.dtype] = torch.float64) -> Heads:
    """A :class:`Heads` module with the weights of a compiled ``bfa.Heads`` (from
    ``bfa.Heads.random``, ``load`` or ``bfa.fit`` on frozen features), to fine-tune in
    PyTorch. dtype: the parameters' dtype (float64, the compiled heads', by default)."""
    core = _core()
    if not isinstance(heads, core.Heads):
        raise TypeError(f"heads must be a bfa.Heads, got {type(heads).__name__}")
    dtype = _stored_dtype(dtype)
    tensors = {k: torch.from_numpy(v) for k, v in heads.to_tensors().items()}
    return _heads_from_tensors(tensors, heads.activation, "bfa.Heads", dtype)


# ---------------------------------------------------------------------------------------
# Pruning through the compiled module
# ---------------------------------------------------------------------------------------


def _core():
    import bfa as core  # the package, which re-exports the compiled module

    if not hasattr(core, "Pruner"):
        raise ImportError("this needs bfa's compiled module (bfa._bfa), which is not importable")
    return core


# module -> [weights key, bfa.Heads, {pruner key: bfa.Pruner}, parameter dtype]; the key
# changes with the weights (an optimizer step or load_state_dict bumps the tensors' version
# counters)
_CACHE: "weakref.WeakKeyDictionary[nn.Module, list]" = weakref.WeakKeyDictionary()
# compiled bfa.Heads passed as they are: id -> (heads, {pruner key: bfa.Pruner}), a few
_CORE_CACHE: dict = {}


def _weights_key(heads: nn.Module) -> Optional[tuple]:
    """Which modules and tensors make the heads, and the tensors' version counters (bumped
    by every in-place write: optimizer steps, load_state_dict). None when the heads are
    not of the form bfa reads (then _describe says why)."""
    try:
        seqs = (heads.intra, heads.inter)
    except AttributeError:
        return None
    key: list = []
    for seq in seqs:
        modules = getattr(seq, "_modules", None)
        if modules is None:
            return None
        for m in modules.values():
            key.append(id(m))
            for p in getattr(m, "_parameters", {}).values():
                if p is not None:
                    key.append((id(p), p.data_ptr(), p._version))
    return tuple(key)


def _export(heads: nn.Module, info: _HeadsInfo):
    """A new bfa.Heads with the module's weights, through the heads file and the library's
    own loader (its checks and messages), in each parameter's dtype: lossless, the loader
    converts every dtype to float64."""
    core = _core()
    with tempfile.TemporaryDirectory(prefix="bfa-heads-") as d:
        path = os.path.join(d, "heads.safetensors")
        _write_safetensors(path, _head_tensors(info, None), {"activation": info.activation})
        return core.Heads.load(path)


def _converted(heads: nn.Module) -> list:
    """[weights key, bfa.Heads, {pruner key: bfa.Pruner}, dtype] of a module, from the cache
    while its weights are unchanged."""
    key = _weights_key(heads)
    hit = _CACHE.get(heads) if key is not None else None
    if hit is not None and hit[0] == key:
        return hit
    info = _describe(heads)
    entry = [key, _export(heads, info), {}, _param_dtype(info)]
    _CACHE[heads] = entry
    return entry


def to_bfa_heads(heads: nn.Module):
    """A compiled ``bfa.Heads`` holding this module's weights (float64, converted
    losslessly from the module's dtype), for ``bfa.Pruner``, ``bfa.aux_loss``, ``bfa.fit``,
    ``Heads.score`` or ``Heads.save``. A new object, the caller's own (``bfa.fit`` trains
    it in place); :func:`prune` keeps its own cached conversion."""
    _core()
    return _export(heads, _describe(heads))


class Pruned(NamedTuple):
    """What :func:`prune` returns."""

    tokens: torch.Tensor  #: [K, D] (or [B, K, D]): rows `kept` of the input, its dtype
    kept: torch.Tensor  #: [K] (or [B, K]) int64 global indices, ascending (position ids)
    selection: Any  #: the bfa.Selection (a list of B of them for a batch)


_OPTION_NAMES = ("alpha", "beta", "saw", "eps", "normalization", "strict")


def prune(
    tokens: torch.Tensor,
    heads: Any,
    layout: Any,
    cls: Optional[torch.Tensor] = None,
    *,
    options: Any = None,
    out: Optional[torch.Tensor] = None,
    side: Sequence[Any] = (),
    threads: int = 1,
    precision: Optional[str] = None,
    **selection: Any,
) -> Pruned:
    """BFA++ pruning of torch CPU tensors by the C++ pruner (``bfa.Pruner``).

    Args:
        tokens: [N, D] or [B, N, D] CPU tensor, float32/float64/float16/bfloat16, any row
            stride with a contiguous last axis; read in place through DLPack (no copy).
        heads: a :class:`Heads` (converted once to ``bfa.Heads`` and cached until its
            weights change) or a ``bfa.Heads``.
        layout: ``bfa.ViewLayout`` or a sequence of (H_v, W_v).
        cls: [V, D_c] (or [B, V, D_c]) summary rows of the tokens' dtype, or None for the
            per-view token means.
        options: a ``bfa.SelectionOptions``; or give its fields as keywords (alpha, beta,
            saw, eps, normalization, strict), not both.
        out: [K, D] (or [B, K, D]) tensor of the tokens' dtype written in place; None
            allocates one.
        side: arrays of N rows gathered with the tokens (``bfa.Pruner.prune``'s side).
        threads: threads of a batch (``prune_batch``).
        precision: 'float32' (Pruner<float>) or 'float64'; None: 'float64' for float64
            heads, else 'float32'.

    Returns:
        :class:`Pruned` (tokens, kept int64, selection). The pruner is cached per
        (heads, layout, options, batch size, threads, precision), so a loop pays its
        configuration once.
    """
    core = _core()
    if not isinstance(tokens, torch.Tensor):
        raise TypeError(f"tokens must be a torch.Tensor, got {type(tokens).__name__}")
    if tokens.device.type != "cpu":
        raise ValueError(f"tokens must be in CPU memory, got device {tokens.device} (move them with .cpu())")
    if tokens.dim() not in (2, 3):
        raise ValueError(f"tokens must be [N, D] or [B, N, D], got shape {list(tokens.shape)}")
    for name, t in (("cls", cls), ("out", out)):
        if t is not None:
            if not isinstance(t, torch.Tensor):
                raise TypeError(f"{name} must be a torch.Tensor or None, got {type(t).__name__}")
            if t.device.type != "cpu":
                raise ValueError(f"{name} must be in CPU memory, got device {t.device}")
    unknown = set(selection) - set(_OPTION_NAMES)
    if unknown:
        raise TypeError(f"prune() got unexpected keyword arguments {sorted(unknown)}")
    if options is not None and selection:
        raise TypeError("give either options or its fields (alpha, beta, ...), not both")
    if options is None:
        options = core.SelectionOptions(**selection)
    elif not isinstance(options, core.SelectionOptions):
        raise TypeError(f"options must be a bfa.SelectionOptions, got {type(options).__name__}")
    if not isinstance(layout, core.ViewLayout):
        layout = core.ViewLayout([tuple(g) for g in _view_grids(layout)])
    threads = _check_count(threads, "threads")
    if isinstance(heads, core.Heads):
        bfa_heads, dtype = heads, torch.float64
        entry = _CORE_CACHE.get(id(heads))
        if entry is None or entry[0] is not heads:
            if len(_CORE_CACHE) >= 8:
                _CORE_CACHE.pop(next(iter(_CORE_CACHE)))
            entry = _CORE_CACHE[id(heads)] = [heads, {}]
        pruners = entry[1]
    else:
        _, bfa_heads, pruners, dtype = _converted(heads)
    if precision is None:
        precision = "float64" if dtype == torch.float64 else "float32"
    batch = tokens.shape[0] if tokens.dim() == 3 else 0
    key = (
        tuple(layout.grids),
        tuple(options.alpha), options.beta, options.saw, options.eps, options.normalization, options.strict,
        max(batch, 1), threads, precision,
    )
    pruner = pruners.get(key)
    if pruner is None:
        pruner = core.Pruner(bfa_heads, layout, options, max_batch=max(batch, 1), threads=threads, precision=precision)
        pruners[key] = pruner
    # Inference: DLPack refuses tensors that require grad; detach() shares the memory.
    x = tokens.detach()
    c = None if cls is None else cls.detach()
    if tokens.dim() == 3:
        pruned, selections = pruner.prune_batch(x, c, out, side)
        kept = torch.empty(len(selections), pruner.output_size, dtype=torch.int64)
        rows = kept.numpy()  # shares kept's memory
        for b, s in enumerate(selections):
            rows[b] = s.kept
        return Pruned(_as_tensor(pruned), kept, list(selections))
    pruned, sel = pruner.prune(x, c, out, side)
    # A copy of K indices: the selection's array is read-only, a torch tensor never is.
    kept = torch.empty(len(sel.kept), dtype=torch.int64)
    kept.numpy()[:] = sel.kept
    return Pruned(_as_tensor(pruned), kept, sel)


def _as_tensor(a: Any) -> torch.Tensor:
    if isinstance(a, torch.Tensor):
        return a
    return torch.from_dlpack(a) if hasattr(a, "__dlpack__") else torch.as_tensor(a)


def _view_grids(layout: Any) -> Tuple[Tuple[int, int], ...]:
    """(H_v, W_v) of every view, checked."""
    if isinstance(layout, (str, bytes)) or not isinstance(layout, Sequence):
        raise TypeError(
            f"layout must be a bfa.ViewLayout or a sequence of (H_v, W_v), got {type(layout).__name__}"
        )
    if len(layout) == 0:
        raise ValueError("layout has no view (V=0)")
    grids = []
    for v, g in enumerate(layout):
        if isinstance(g, (str, bytes)) or not isinstance(g, Sequence) or len(g) != 2:
            raise TypeError(f"layout[{v}] must be a grid (H_v, W_v), got {g!r}")
        grids.append((_check_count(g[0], f"layout[{v}] H"), _check_count(g[1], f"layout[{v}] W")))
    return tuple(grids)
