"""Intra-IP and Inter-IP as an ``nn.Module`` (:class:`Heads`), the MLPs of the form bfa
computes (building them, checking and describing a module), and the logits of tokens
(docs/python-torch.md, "Heads")."""

from __future__ import annotations

from typing import Any, NamedTuple, Optional, Sequence, Tuple

import torch
from torch import nn

from ._common import _check_count, _view_grids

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



def _check_widths(hidden: Any, what: str) -> Tuple[int, ...]:
    if isinstance(hidden, (str, bytes)) or not isinstance(hidden, Sequence):
        raise TypeError(f"{what} must be a sequence of ints (e.g. (256,)), got {type(hidden).__name__}")
    return tuple(_check_count(h, f"{what}[{i}]") for i, h in enumerate(hidden))


def _sequential(layers: Sequence[Tuple[int, nn.Linear]], activation: str) -> nn.Sequential:
    """nn.Sequential of (index, Linear) pairs in order: the activation right after each layer
    but the last, then nn.Identity up to the next layer's index (where a Dropout stood, say)."""
    modules: list = []
    for index, layer in layers:
        if modules:
            modules.append(_activation_module(activation))
        while len(modules) < index:
            modules.append(nn.Identity())
        modules.append(layer)
    return nn.Sequential(*modules)


def _mlp(widths: Sequence[int], activation: str, **factory: Any) -> nn.Sequential:
    """Sequential(Linear, act, Linear, ..., Linear): Linear layers at indices 0, 2, 4, ..."""
    layers = [nn.Linear(widths[k], widths[k + 1], **factory) for k in range(len(widths) - 1)]
    return _sequential([(2 * k, layer) for k, layer in enumerate(layers)], activation)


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

