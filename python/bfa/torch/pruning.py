"""Pruning torch CPU tensors by the compiled pruner (:func:`prune`, :class:`Pruned`), the
cache of converted heads and configured pruners behind it, and :func:`to_bfa_heads`
(docs/python-torch.md, "prune")."""

from __future__ import annotations

import os
import tempfile
import weakref
from typing import Any, NamedTuple, Optional, Sequence

import torch
from torch import nn

from ._common import _check_count, _core, _view_grids
from .files import _write_heads
from .heads import _describe, _HeadsInfo, _param_dtype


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
        _write_heads(path, info, None)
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
    _check_cpu_tensor(tokens, "tokens", hint=" (move them with .cpu())")
    if tokens.dim() not in (2, 3):
        raise ValueError(f"tokens must be [N, D] or [B, N, D], got shape {list(tokens.shape)}")
    for name, t in (("cls", cls), ("out", out)):
        if t is not None:
            _check_cpu_tensor(t, name, expected="a torch.Tensor or None")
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


def _check_cpu_tensor(t: Any, what: str, *, expected: str = "a torch.Tensor", hint: str = "") -> None:
    """Checks that `t` is a torch tensor in CPU memory, the only memory bfa.Pruner reads."""
    if not isinstance(t, torch.Tensor):
        raise TypeError(f"{what} must be {expected}, got {type(t).__name__}")
    if t.device.type != "cpu":
        raise ValueError(f"{what} must be in CPU memory, got device {t.device}{hint}")


def _as_tensor(a: Any) -> torch.Tensor:
    if isinstance(a, torch.Tensor):
        return a
    return torch.from_dlpack(a) if hasattr(a, "__dlpack__") else torch.as_tensor(a)
