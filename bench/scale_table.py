#!/usr/bin/python3
"""Cost growth of every part of a prune, from bfa_bench's `scale/` benchmarks.

3 views of G x G patches, token width D; per-call thread CPU time (p50, microseconds).
SAW, the top-k (`rank`) and the whole selection depend on G only; the GEMM floor, the
heads, the gather and the full prune on G and D. Run through bench/run_compare.sh scale.
"""

import argparse
import json
import re
import subprocess


def run(binary, min_time):
    out = subprocess.run([binary, "--benchmark_filter=^scale/", f"--benchmark_min_time={min_time}",
                          "--benchmark_format=json"], check=True, capture_output=True,
                         text=True).stdout
    res = {}
    for b in json.loads(out)["benchmarks"]:
        res[b["name"].replace("/manual_time", "")] = b["cpu_p50_us"]
    return res


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--bench", action="append", default=[], help="LABEL=PATH of a bfa_bench")
    ap.add_argument("--min-time", type=float, default=0.3)
    args = ap.parse_args()
    for spec in args.bench:
        label, path = spec.split("=", 1) if "=" in spec else ("bfa", spec)
        r = run(path, args.min_time)
        grids = sorted({int(m.group(1)) for k in r for m in [re.search(r"/g(\d+)", k)] if m})
        dims = sorted({int(m.group(1)) for k in r for m in [re.search(r"/d(\d+)", k)] if m})
        print(f"[{label}] per-call p50, microseconds (thread CPU time)")
        head = (f"{'G':>3} {'N':>6} {'D':>5} {'floor':>10} {'heads':>10} {'SAW':>8} {'rank':>7} "
                f"{'select':>8} {'gather':>8} {'prune':>10} {'SAW/heads':>10} {'prune/floor':>12}")
        print(head)
        print("-" * len(head))
        for g in grids:
            saw, rank, sel = (r.get(f"scale/{k}/g{g}", float("nan")) for k in
                              ("saw", "rank", "selection"))
            for d in dims:
                key = f"g{g}/d{d}"
                fl, he, ga, pr = (r.get(f"scale/{k}/{key}", float("nan")) for k in
                                  ("floor", "heads", "gather", "prune"))
                print(f"{g:>3} {3 * g * g:>6} {d:>5} {fl:>10.1f} {he:>10.1f} {saw:>8.1f} "
                      f"{rank:>7.1f} {sel:>8.1f} {ga:>8.1f} {pr:>10.1f} {100 * saw / he:>9.2f}% "
                      f"{pr / fl:>12.3f}")
        print()


if __name__ == "__main__":
    main()
