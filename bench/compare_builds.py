#!/usr/bin/env python3
"""Side-by-side timing of several bfa_bench builds (no PyTorch): round after round, every
build runs the same benchmarks in turn, so each round sees the same machine state; prints
the median over rounds of each build's thread CPU time (p50) with the rounds' spread, and
each build's speed relative to the reference build (the first --bench unless --ref).

    bench/compare_builds.py --bench plain=build/release-plain/bench/bfa_bench \\
        --bench native=build/release/bench/bfa_bench --ref native --rounds 5
"""
import argparse
import json
import statistics
import subprocess
import sys

SHAPES = ("pi0", "rdt3", "rdt6")
DEFAULT = [f"{k}/{s}" for s in SHAPES for k in ("selection", "saw", "heads", "floor", "gather",
                                                "prune")]


def run(binary, names, min_time):
    pattern = "^(" + "|".join(names) + ")(/manual_time)?$"
    out = subprocess.run([binary, f"--benchmark_filter={pattern}",
                          f"--benchmark_min_time={min_time}", "--benchmark_format=json"],
                         check=True, capture_output=True, text=True).stdout
    data = json.loads(out)
    res = {b["name"].replace("/manual_time", ""): b["cpu_p50_us"] for b in data["benchmarks"]}
    return res, data["context"]


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bench", action="append", required=True, help="LABEL=PATH (repeatable)")
    ap.add_argument("--ref", help="label the ratios are taken against (default: the first)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--min-time", type=float, default=0.3, help="seconds per benchmark")
    ap.add_argument("--only", default="", help="comma-separated benchmark names")
    ap.add_argument("--json", help="write every round's numbers here")
    args = ap.parse_args()
    names = [n for n in args.only.split(",") if n] or DEFAULT
    benches = [b.split("=", 1) for b in args.bench]
    labels = [label for label, _ in benches]
    ref = args.ref or labels[0]
    rounds = {label: [] for label in labels}
    context = {}
    for i in range(args.rounds):
        order = benches if i % 2 == 0 else benches[::-1]  # alternate who runs first
        for label, path in order:
            res, context[label] = run(path, names, args.min_time)
            rounds[label].append(res)
        print(f"round {i + 1}/{args.rounds} done", file=sys.stderr)
    for label in labels:
        c = context[label]
        print(f"{label}: isa={c.get('bfa_isa')} gemm={c.get('bfa_gemm')} "
              f"blas_core={c.get('blas_core')} eigen_simd={c.get('eigen_simd')} "
              f"load={c.get('load_avg')}")
    print(f"median of {args.rounds} rounds, us of thread CPU time per call (p50) "
          f"[min-max over rounds]; x = {ref} time / build time (> 1: faster than {ref})")
    head = f"{'benchmark':<16}" + "".join(f"{label:>26}" for label in labels)
    head += "".join(f"{'x ' + label:>10}" for label in labels if label != ref)
    print(head)
    print("-" * len(head))
    for name in names:
        line = f"{name:<16}"
        med = {}
        for label in labels:
            xs = [r[name] for r in rounds[label] if name in r]
            med[label] = statistics.median(xs)
            line += f"{med[label]:>10.1f} [{min(xs):>6.1f}-{max(xs):>6.1f}]"
        for label in labels:
            if label != ref:
                line += f"{med[ref] / med[label]:>10.3f}"
        print(line)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"rounds": rounds, "context": context}, fh, indent=1)


if __name__ == "__main__":
    main()
