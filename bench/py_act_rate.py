#!/usr/bin/env python3
"""Python's view of a policy server's transports: how many `PolicyClient.act` calls per second
one Python process gets, one observation per call, back to back (as a Gymnasium actor that needs
each action before its next step), through each address given, alternating between them.

    maxent serve --checkpoint runs/p --listen 127.0.0.1:50061 --uds /tmp/policy.sock &
    clients/python/.venv/bin/python bench/py_act_rate.py \\
        --addr http://127.0.0.1:50061 --addr unix:/tmp/policy.sock --rounds 3

One JSON line per address and round: {"addr", "round", "calls", "calls_per_s", "p50_us",
"p99_us"}, then one line per address with the median calls/s over the rounds. The client is the
package's `PolicyClient` (unary `Act` calls), with deterministic actions.
"""

import argparse
import json
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "clients", "python"))

import numpy as np  # noqa: E402

from maxent_client import PolicyClient  # noqa: E402


def measure(addr, seconds, obs):
    with PolicyClient(addr) as pi:
        pi.spec()
        end = time.perf_counter() + seconds * 0.2
        while time.perf_counter() < end:  # warm-up: the connection opens, caches fill
            pi.act(obs)
        lat = []
        t0 = time.perf_counter()
        end = t0 + seconds
        while True:
            t = time.perf_counter()
            if t >= end:
                break
            pi.act(obs)
            lat.append(time.perf_counter() - t)
        wall = time.perf_counter() - t0
    lat.sort()
    pct = lambda q: lat[min(len(lat) - 1, int(q * len(lat)))] * 1e6  # noqa: E731
    return {"calls": len(lat), "calls_per_s": len(lat) / wall, "p50_us": pct(0.5), "p99_us": pct(0.99)}


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--addr", action="append", required=True, help="a server address (repeat)")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--seconds", type=float, default=3.0, help="measured per address and round")
    a = p.parse_args()
    obs = np.array([[1.0, 0.0, 0.5]], np.float32)
    rates = {addr: [] for addr in a.addr}
    for r in range(a.rounds):
        for addr in a.addr:
            m = measure(addr, a.seconds, obs)
            rates[addr].append(m["calls_per_s"])
            print(json.dumps({"addr": addr, "round": r, **m}), flush=True)
    for addr, v in rates.items():
        print(json.dumps({"addr": addr, "median_calls_per_s": statistics.median(v), "rounds": len(v)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
