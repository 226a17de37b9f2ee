#!/usr/bin/python3
"""BFA++ pruning written as a PyTorch user would, timed next to bfa's C++ benchmark.

The same pipeline as bfa::Pruner at the same shapes (pi0: 3 x 16x16, RDT: 3 x 27x27 and
6 x 27x27; D = 1152; heads D -> 256 -> 1 and V*D -> 64 -> V with GELU; alpha (0.3, 0.2,
0.2) per camera, beta 0.5), on one thread:

  heads      nn.Sequential(Linear, GELU, Linear) + sigmoid; summaries = per-view means
  SAW        a precomputed dense [N_v, N_v] kernel 1/(d + eps), one matmul per call
  selection  minmax per view; the tie rule (larger value, then smaller index) through
             stable sorts: a stable descending sort keeps equal values in index order
  selection_topk
             the same with torch.topk per view, then over the survivors, and one sort
             of the K kept indices: what a PyTorch user writes when ties do not matter
             (torch.topk does not promise the tie rule). Compared with bfa's
             selection/<shape>, which keeps the tie rule.
  gather     index_select of the kept rows (tokens and one side array)

Run it through bench/run_compare.sh, which also runs the C++ benchmark (bfa_bench) in
the same process tree, round after round, and prints one table of ratios. Alone it
prints its own timings as JSON:

  /usr/bin/python3 bench/compare_torch.py --json out.json

Needs Debian's python3-torch and python3-numpy only (the system interpreter).
"""

import argparse
import ctypes
import json
import math
import os
import statistics
import subprocess
import sys
import time

import torch
import torch.nn as nn

D = 1152
EPS = 0.01
BETA = 0.5
SHAPES = {
    "pi0": (3, 16, 16, [0.3, 0.2, 0.2]),
    "rdt3": (3, 27, 27, [0.3, 0.2, 0.2]),
    "rdt6": (6, 27, 27, [0.3, 0.2, 0.2, 0.3, 0.2, 0.2]),
}


# --- the BLAS under torch ---------------------------------------------------------------

def _openblas():
    for name in ("libopenblas.so.0", "libblas.so.3"):
        try:
            lib = ctypes.CDLL(name)
            lib.openblas_get_corename.restype = ctypes.c_char_p
            return lib
        except (OSError, AttributeError):
            continue
    return None


OPENBLAS = _openblas()


def blas_core():
    return OPENBLAS.openblas_get_corename().decode() if OPENBLAS else "unknown"


def set_threads(n):
    """torch's own team and OpenBLAS's, both to n."""
    torch.set_num_threads(n)
    if OPENBLAS:
        OPENBLAS.openblas_set_num_threads(n)


# --- the pipeline -----------------------------------------------------------------------

class TorchBfa:
    def __init__(self, views, rows, cols, alpha, dim=D, seed=0):
        torch.manual_seed(seed)
        self.V, self.Nv, self.D = views, rows * cols, dim
        self.intra = nn.Sequential(nn.Linear(dim, 256), nn.GELU(), nn.Linear(256, 1)).eval()
        self.inter = nn.Sequential(nn.Linear(views * dim, 64), nn.GELU(),
                                   nn.Linear(64, views)).eval()
        r = torch.arange(rows).repeat_interleave(cols).float()
        c = torch.arange(cols).repeat(rows).float()
        dist = torch.sqrt((r[:, None] - r[None, :]) ** 2 + (c[:, None] - c[None, :]) ** 2)
        self.kernel = 1.0 / (dist + EPS)  # [N_v, N_v], symmetric
        keep = [self.Nv - math.floor(a * self.Nv + 1e-9) for a in alpha]
        self.keep = torch.tensor(keep)[:, None]
        self.keep_list = keep
        self.rank = torch.arange(self.Nv)[None, :]
        self.offsets = (torch.arange(views) * self.Nv)[:, None]
        m = sum(keep)
        self.M = m
        self.K = m - math.floor(BETA * m + 1e-9)

    def heads(self, tokens):
        s_intra = torch.sigmoid(self.intra(tokens)).squeeze(-1)
        summary = tokens.view(self.V, self.Nv, self.D).mean(1).reshape(1, -1)
        s_inter = torch.sigmoid(self.inter(summary)).squeeze(0)
        return s_intra, s_inter

    def saw(self, s_intra):
        r = s_intra.view(self.V, self.Nv) @ self.kernel
        lo = r.amin(1, keepdim=True)
        span = r.amax(1, keepdim=True) - lo
        return torch.where(span > 0, (r - lo) / span, torch.ones_like(r))

    def select(self, s_intra, s_inter):
        s_intra = torch.nan_to_num(s_intra, nan=0.0, posinf=0.0, neginf=0.0)
        s_inter = torch.nan_to_num(s_inter, nan=0.0, posinf=0.0, neginf=0.0)
        refined = self.saw(s_intra)
        order = torch.sort(refined, dim=1, descending=True, stable=True).indices
        survivors = (order + self.offsets)[self.rank < self.keep]
        survivors = torch.sort(survivors).values  # ascending: ties go to the smaller index
        f = (s_inter[:, None] * refined).reshape(-1)[survivors]
        top = torch.sort(f, descending=True, stable=True).indices[: self.K]
        return torch.sort(survivors[top]).values

    def select_topk(self, s_intra, s_inter):
        s_intra = torch.nan_to_num(s_intra, nan=0.0, posinf=0.0, neginf=0.0)
        s_inter = torch.nan_to_num(s_inter, nan=0.0, posinf=0.0, neginf=0.0)
        refined = self.saw(s_intra)
        survivors = torch.cat([torch.topk(refined[v], k, sorted=False).indices + v * self.Nv
                               for v, k in enumerate(self.keep_list)])
        f = (s_inter[:, None] * refined).reshape(-1)[survivors]
        top = torch.topk(f, self.K, sorted=False).indices
        return torch.sort(survivors[top]).values

    def gather(self, tokens, side, kept):
        return tokens.index_select(0, kept), side.index_select(0, kept)

    def prune(self, tokens):
        kept = self.select(*self.heads(tokens))
        return tokens.index_select(0, kept), kept

    # Batch: one GEMM over all B*N rows, the selection vectorised over the batch.
    def prune_batch(self, tokens):  # [B*N, D]
        b = tokens.shape[0] // (self.V * self.Nv)
        s_intra = torch.sigmoid(self.intra(tokens)).view(b, self.V, self.Nv)
        summary = tokens.view(b, self.V, self.Nv, self.D).mean(2).reshape(b, -1)
        s_inter = torch.sigmoid(self.inter(summary))  # [B, V]
        r = s_intra @ self.kernel
        lo = r.amin(2, keepdim=True)
        span = r.amax(2, keepdim=True) - lo
        refined = torch.where(span > 0, (r - lo) / span, torch.ones_like(r))
        order = torch.sort(refined, dim=2, descending=True, stable=True).indices
        mask = (self.rank < self.keep).expand(b, -1, -1)
        survivors = (order + self.offsets)[mask].view(b, self.M)
        survivors = torch.sort(survivors, dim=1).values
        f = (s_inter[:, :, None] * refined).reshape(b, -1).gather(1, survivors)
        top = torch.sort(f, dim=1, descending=True, stable=True).indices[:, : self.K]
        kept = torch.sort(survivors.gather(1, top), dim=1).values
        rows = (kept + (torch.arange(b) * self.V * self.Nv)[:, None]).reshape(-1)
        return tokens.index_select(0, rows)


# --- timing -----------------------------------------------------------------------------

def clock_overhead(clock):
    best = float("inf")
    for _ in range(2000):
        t0 = clock()
        best = min(best, clock() - t0)
    return best


def time_calls(fn, min_time=0.5, min_calls=5, max_calls=100000, warmup=3):
    """Per-call thread CPU time and wall time (ns), like bfa_bench's CallTimer."""
    for _ in range(warmup):
        fn()
    cpu, wall = [], []
    cpu_over, wall_over = clock_overhead(time.thread_time_ns), clock_overhead(time.perf_counter_ns)
    start = time.perf_counter()
    while len(wall) < max_calls and (len(wall) < min_calls or time.perf_counter() - start < min_time):
        c0, w0 = time.thread_time_ns(), time.perf_counter_ns()
        fn()
        w1, c1 = time.perf_counter_ns(), time.thread_time_ns()
        wall.append(max(w1 - w0 - wall_over, 0))
        cpu.append(max(c1 - c0 - cpu_over, 0))
    return summarize(cpu, wall)


def pct(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * (len(xs) - 1) + 0.5))]


def summarize(cpu, wall):
    return {
        "calls": len(wall),
        "cpu_p50_us": pct(cpu, 0.5) * 1e-3,
        "cpu_p99_us": pct(cpu, 0.99) * 1e-3,
        "p50_us": pct(wall, 0.5) * 1e-3,
        "p99_us": pct(wall, 0.99) * 1e-3,
    }


def run_torch(names, min_time):
    results = {}
    with torch.inference_mode():
        for shape, (views, rows, cols, alpha) in SHAPES.items():
            want = [n for n in names if n.split("/")[1] == shape]
            if not want:
                continue
            set_threads(1)
            m = TorchBfa(views, rows, cols, alpha)
            n = views * rows * cols
            g = torch.Generator().manual_seed(42)
            tokens = torch.rand(n, D, generator=g) * 2 - 1
            side = torch.rand(n, D, generator=g)
            s_intra = torch.rand(n, generator=g) * 0.998 + 0.001
            s_inter = torch.rand(views, generator=g) * 0.998 + 0.001
            kept = m.select(s_intra, s_inter)
            w1 = m.intra[0].weight
            jobs = {
                "selection": lambda: m.select(s_intra, s_inter),
                "selection_topk": lambda: m.select_topk(s_intra, s_inter),
                "saw": lambda: m.saw(s_intra),
                "heads": lambda: m.heads(tokens),
                "floor": lambda: torch.matmul(tokens, w1.t()),
                "prune": lambda: m.prune(tokens),
                "gather": lambda: m.gather(tokens, side, kept),
            }
            for kind, fn in jobs.items():
                name = f"{kind}/{shape}"
                if name in want:
                    results[name] = time_calls(fn, min_time)
            batch_names = [x for x in want if x.startswith("batch32/")]
            if batch_names:
                big = torch.rand(32 * n, D, generator=g) * 2 - 1
                for name in batch_names:
                    threads = int(name.rsplit(":", 1)[1])
                    set_threads(threads)
                    results[name] = time_calls(lambda: m.prune_batch(big), min_time, min_calls=3)
                    results[name]["obs_per_s"] = 32 / (results[name]["p50_us"] * 1e-6)
                del big
                set_threads(1)
    return results


# --- the C++ side and the table ---------------------------------------------------------

def run_cxx(binary, names, min_time):
    """One bfa_bench run over the named benchmarks; returns name -> counters."""
    pattern = "^(" + "|".join(names) + ")(/manual_time)?$"
    out = subprocess.run(
        [binary, f"--benchmark_filter={pattern}", f"--benchmark_min_time={min_time}",
         "--benchmark_format=json"],
        check=True, capture_output=True, text=True).stdout
    data = json.loads(out)
    res = {}
    for b in data["benchmarks"]:
        name = b["name"].replace("/manual_time", "")
        res[name] = {k: b[k] for k in ("p50_us", "p99_us", "cpu_p50_us", "cpu_p99_us",
                                       "own_p50_us", "own_p99_us", "switched",
                                       "prune/floor", "floor_cpu_p50_us", "prune_cpu_p50_us")
                     if k in b}
        if name.startswith("batch32/"):
            res[name]["obs_per_s"] = 32 / (b["p50_us"] * 1e-6)
    return res, data["context"]


# Torch-only peers and the bfa benchmark each is compared with.
PEER_OF = {f"selection_topk/{s}": f"selection/{s}" for s in SHAPES}


def median_over_rounds(rounds, name, key):
    xs = [r[name][key] for r in rounds if name in r and key in r[name]]
    return statistics.median(xs) if xs else float("nan"), xs


DEFAULT_NAMES = [f"{k}/{s}" for s in SHAPES for k in
                 ("selection", "selection_topk", "saw", "heads", "floor", "gather", "prune")]
CXX_ONLY = [f"prune_over_floor/{s}" for s in SHAPES]
# The machine's own tail at the selection's call lengths (bench_selection.cpp's spin/Tus).
SPINS = [f"spin/{t}us" for t in (5, 10, 50, 100)]
BATCH_NAMES = [f"batch32/{s}/threads:{t}" for s in SHAPES for t in (1, 2)]


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bench", action="append", default=[],
                    help="bfa_bench binary, LABEL=PATH (repeatable: eigen=..., blas=...)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--min-time", type=float, default=0.5, help="seconds per benchmark")
    ap.add_argument("--batch", action="store_true", help="also batch 32 on 1 and 2 threads")
    ap.add_argument("--only", default="", help="comma-separated benchmark names")
    ap.add_argument("--json", help="write every round's raw numbers here")
    args = ap.parse_args()

    names = [n for n in args.only.split(",") if n] or (DEFAULT_NAMES +
                                                        (BATCH_NAMES if args.batch else []))
    benches = [b.split("=", 1) if "=" in b else ("bfa", b) for b in args.bench]
    rounds = {label: [] for label, _ in benches}
    rounds["torch"] = []
    context = {}
    env = {k: os.environ.get(k, "(unset)") for k in
           ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    cxx_names = [n for n in names if n not in PEER_OF]
    cxx_names += [PEER_OF[n] for n in names if n in PEER_OF and PEER_OF[n] not in cxx_names]
    cxx_names += [n for n in CXX_ONLY + SPINS if not args.only]
    for i in range(args.rounds):
        for label, path in benches:
            res, context[label] = run_cxx(path, cxx_names, args.min_time)
            rounds[label].append(res)
        rounds["torch"].append(run_torch(names, args.min_time))
        print(f"round {i + 1}/{args.rounds} done", file=sys.stderr)

    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, "
          f"OpenBLAS core {blas_core()}; env {env}")
    for label, ctx in context.items():
        print(f"bfa_bench[{label}]: gemm={ctx.get('bfa_gemm')} blas_core={ctx.get('blas_core')} "
              f"simd={ctx.get('eigen_simd')}; load average {ctx.get('load_avg')}")
    print(f"median of {args.rounds} rounds; per-call times are thread CPU time (p50), "
          f"batch rows are wall time; ratio = torch / bfa (> 1: bfa is faster); "
          f"selection_topk rows: torch's topk peer against bfa's selection")
    labels = [label for label, _ in benches]
    # Each column at least two characters wider than its header, so long labels stay apart.
    widths = {label: (max(12, len(label) + 5), max(14, len(label) + 10), max(12, len(label) + 8))
              for label in labels}
    head = f"{'benchmark':<24}{'torch us':>11}"
    for label in labels:
        w1, w2, w3 = widths[label]
        head += f"{label + ' us':>{w1}}{label + ' p99/p50':>{w2}}{'torch/' + label:>{w3}}"
    print(head)
    print("-" * len(head))
    for name in names:
        is_batch = name.startswith("batch32/")
        key = "p50_us" if is_batch else "cpu_p50_us"
        t, _ = median_over_rounds(rounds["torch"], name, key)
        line = f"{name:<24}{t:>11.1f}"
        cxx = PEER_OF.get(name, name)
        for label in labels:
            c, _ = median_over_rounds(rounds[label], cxx, key)
            p99, _ = median_over_rounds(rounds[label], cxx, key.replace("p50", "p99"))
            w1, w2, w3 = widths[label]
            line += f"{c:>{w1}.1f}{p99 / c:>{w2}.2f}{t / c:>{w3}.2f}"
        print(line)
    # Derived rows: prune over the floor, and batch scaling from 1 to 2 threads.
    print()
    for label in labels:
        for s in SHAPES:
            r, rs = median_over_rounds(rounds[label], f"prune_over_floor/{s}", "prune/floor")
            if r == r:
                print(f"{label}: prune/{s} over its floor (paired calls) = {r:.3f} "
                      f"(rounds: {', '.join(f'{x:.3f}' for x in rs)})")
            o1, _ = median_over_rounds(rounds[label], f"batch32/{s}/threads:1", "obs_per_s")
            o2, _ = median_over_rounds(rounds[label], f"batch32/{s}/threads:2", "obs_per_s")
            if o1 == o1 and o2 == o2:
                print(f"{label}: batch32/{s} 2 threads / 1 thread = {o2 / o1:.2f}x "
                      f"({o1:.1f} -> {o2:.1f} obs/s)")
    # Tails of the selection next to the machine's own (spin), in the three measures of
    # bench_common.hpp's CallTimer: thread CPU time, wall time, and wall time of the calls
    # without a context switch ("own core").
    print()
    tail_w = {label: max(14, len(label) + 7) for label in labels}
    print(f"{'tail (p99/p50)':<24}" + "".join(f"{label + ' ' + m:>{tail_w[label]}}"
                                               for label in labels
                                               for m in ("p50", "cpu", "wall", "own")))
    for name in [f"selection/{s}" for s in SHAPES if f"selection/{s}" in names] + (
            SPINS if not args.only else []):
        line = f"{name:<24}"
        for label in labels:
            vals = {k: median_over_rounds(rounds[label], name, k)[0] for k in
                    ("cpu_p50_us", "cpu_p99_us", "p50_us", "p99_us", "own_p50_us", "own_p99_us")}
            w = tail_w[label]
            line += (f"{vals['cpu_p50_us']:>{w}.1f}"
                     f"{vals['cpu_p99_us'] / vals['cpu_p50_us']:>{w}.2f}"
                     f"{vals['p99_us'] / vals['p50_us']:>{w}.2f}"
                     f"{vals['own_p99_us'] / vals['own_p50_us']:>{w}.2f}")
        print(line)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"rounds": rounds, "context": context, "env": env}, fh, indent=1)


if __name__ == "__main__":
    main()
