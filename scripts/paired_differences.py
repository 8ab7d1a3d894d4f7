"""Paired differences between methods of `godeform eval` result files:

    python scripts/paired_differences.py BASE RESULTS.jsonl [RESULTS.jsonl ...] [--selection random]

For every method in the files and each split (seen, unseen): the mean over shared
(target, template) pairs of (method - BASE) in CD x 1e3 and EMD x 1e2, with its standard error, and the
share of targets where the method is better in CD. A method matches BASE by its name
or by the last component of a `predictions:DIR` name.
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import sys


def short(name: str) -> str:
    return name.rstrip("/").rsplit("/", 1)[-1] if name.startswith("predictions:") else name


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("base")
    parser.add_argument("results", nargs="+")
    parser.add_argument("--selection", default="random")
    args = parser.parse_args(argv)
    by = collections.defaultdict(dict)
    for path in args.results:
        with open(path) as f:
            for line in f:
                if line.strip():
                    r = json.loads(line)
                    if r["selection"] == args.selection:
                        by[short(r["method"])][(r["target"], r["template"])] = r
    if args.base not in by:
        print(f"error: no method {args.base!r} under {args.selection} in {', '.join(args.results)}", file=sys.stderr)
        return 2
    base = by[args.base]
    print(f"| method - {args.base} | split | pairs | dCD x1e3 | dEMD x1e2 | better CD |")
    print("|---|---|---:|---:|---:|---:|")
    for name, rows in sorted(by.items()):
        if name == args.base:
            continue
        for seen in (True, False):
            shared = [k for k, r in rows.items() if r["seen"] == seen and k in base]
            if len(shared) < 2:
                continue
            cells = []
            for key, scale in (("cd", 1e3), ("emd", 1e2)):
                d = [(rows[t][key] - base[t][key]) * scale for t in shared]
                mean = sum(d) / len(d)
                se = math.sqrt(sum((x - mean) ** 2 for x in d) / (len(d) - 1) / len(d))
                cells.append(f"{mean:+.2f} ± {se:.2f}")
            better = sum(rows[t]["cd"] < base[t]["cd"] for t in shared) / len(shared)
            print(f"| {name} | {'seen' if seen else 'unseen'} | {len(shared)} | {cells[0]} | {cells[1]} | {better:.0%} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
