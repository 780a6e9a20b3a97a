#!/usr/bin/python3
"""Routing latency from Python: pwmerge.Router.route per decision on a bank's context file,
beside the same decisions made by `pwmerge route` (the C++ command) in one process.

    bench/python_route.py BANK [--threads N] [--repeat R]

BANK is a `pwmerge synth --contexts N` folder (experts/ and contexts.safetensors). Prints p50 and
p90 milliseconds per decision for Python (context arrays read in place) and checks every
decision against `pwmerge route --json`. Needs PYTHONPATH=build/python and build/cli/pwmerge.
"""
import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

import pwmerge

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests", "python"))
from conftest import read_safetensors  # noqa: E402  (the tests' numpy safetensors reader)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("bank")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--cli", default=os.path.join(os.path.dirname(__file__), "..", "build", "cli", "pwmerge"))
    args = parser.parse_args()
    contexts = read_safetensors(os.path.join(args.bank, "contexts.safetensors"))
    bank = pwmerge.Bank(os.path.join(args.bank, "experts"))
    router = pwmerge.Router(bank)
    episodes = len(contexts["context"])
    masks = [contexts["mask"][e].astype(bool) for e in range(episodes)]
    times, decisions = [], []
    for _ in range(args.repeat):
        decisions = []
        for e in range(episodes):
            start = time.perf_counter()
            decisions.append(router.route(contexts["context"][e], mask=masks[e], threads=args.threads))
            times.append(time.perf_counter() - start)
    out = subprocess.run([args.cli, "route", "--experts-dir", os.path.join(args.bank, "experts"), "--context",
                          os.path.join(args.bank, "contexts.safetensors"), "--threads", str(args.threads), "--json"],
                         capture_output=True, text=True, check=True)
    report = json.loads(out.stdout)
    same = all(d.to_dict() == {k: v for k, v in c.items() if k not in ("episode", "label")}
               for d, c in zip(decisions, report["decisions"]))
    ms = np.array(times) * 1e3
    print(f"{len(bank)} experts, {len(router.layers)} scoring layers, {episodes} episodes x {args.repeat}, threads {args.threads}")
    print(f"Python Router.route: p50 {np.percentile(ms, 50):.2f} ms, p90 {np.percentile(ms, 90):.2f} ms per decision")
    print(f"pwmerge route (same episodes, one process): {1e3 * report['timings']['route_s'] / episodes:.2f} ms per decision (mean)")
    print(f"decisions identical to pwmerge route: {same}")


if __name__ == "__main__":
    main()
