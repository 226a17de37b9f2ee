"""The auxiliary loss L_aux of BFA++ post-training in torch operations (:func:`aux_loss`,
:class:`AuxLoss`; docs/python-torch.md, "aux_loss")."""

from __future__ import annotations

import math
import numbers
from typing import Any, NamedTuple, Optional, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from .heads import _describe, _logits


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
