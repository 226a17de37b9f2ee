"""Checks and look-ups that several modules of bfa.torch share: counts, view grids, the
compiled module."""

from __future__ import annotations

import numbers
from typing import Any, Sequence, Tuple


def _check_count(value: Any, what: str, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{what} must be an int, got {type(value).__name__}")
    if value < minimum:
        raise ValueError(f"{what}={value} must be >= {minimum}")
    return int(value)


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


def _core():
    import bfa as core  # the package, which re-exports the compiled module

    if not hasattr(core, "Pruner"):
        raise ImportError("this needs bfa's compiled module (bfa._bfa), which is not importable")
    return core

