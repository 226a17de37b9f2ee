"""An independent pure-numpy implementation of docs/semantics.md (SAW, normalisation,
hierarchical selection with the tie rule), written from the specification alone, for the
tests."""

import math

import numpy as np


def default_alpha(views):
    return [0.3, 0.2, 0.2] if views == 3 else [0.2] * views


def saw(scores, grid, eps):
    """R[n] = sum_i s[i] / (|p_n - p_i| + eps) over one view's H x W grid (raster order),
    summed in ascending i."""
    h, w = grid
    r, c = np.divmod(np.arange(h * w), w)
    dist = np.sqrt((r[:, None] - r[None, :]) ** 2 + (c[:, None] - c[None, :]) ** 2)
    terms = scores[None, :] / (dist + eps)
    out = np.zeros(h * w)
    for i in range(h * w):  # ascending order, one term at a time
        out += terms[:, i]
    return out


def normalize(r, mode):
    if mode == "none":
        return r.copy()
    if mode == "minmax":
        lo, hi = r.min(), r.max()
        return np.ones_like(r) if not hi > lo else (r - lo) / (hi - lo)
    if mode == "max":
        hi = r.max()
        return np.ones_like(r) if not hi > 0 else r / hi
    raise ValueError(mode)


def top(keys, indices, k):
    """The k entries with the largest key; equal keys: the smaller global index wins."""
    order = sorted(range(len(keys)), key=lambda j: (-keys[j], indices[j]))
    return sorted(indices[j] for j in order[:k])


def select(intra, inter, grids, alpha=None, beta=0.5, saw_on=True, eps=0.01, norm="minmax"):
    """Returns (kept, kept_per_view, refined, replaced)."""
    intra = np.asarray(intra, dtype=np.float64).copy()
    inter = np.asarray(inter, dtype=np.float64).copy()
    replaced = int((~np.isfinite(intra)).sum() + (~np.isfinite(inter)).sum())
    intra[~np.isfinite(intra)] = 0.0
    inter[~np.isfinite(inter)] = 0.0
    alpha = default_alpha(len(grids)) if alpha is None else alpha
    survivors, keys, refined = [], [], []
    off = 0
    for v, (h, w) in enumerate(grids):
        n = h * w
        s = intra[off:off + n]
        r = saw(s, (h, w), eps) if saw_on else s.copy()
        hat = normalize(r, norm)
        refined.append(hat)
        drop = math.floor(alpha[v] * n + 1e-9)
        local = top(list(hat), list(range(off, off + n)), n - drop)
        survivors += local
        keys += [inter[v] * hat[g - off] for g in local]
        off += n
    m = len(survivors)
    k = m - math.floor(beta * m + 1e-9)
    kept = top(keys, survivors, k)
    bounds = np.cumsum([0] + [h * w for h, w in grids])
    per_view = [sum(1 for g in kept if bounds[v] <= g < bounds[v + 1]) for v in range(len(grids))]
    return np.array(kept, dtype=np.int64), per_view, np.concatenate(refined), replaced
