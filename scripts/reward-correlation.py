#!/usr/bin/env python3
"""Pearson correlation of a learned reward network f with the env's true reward over the
states (and actions) of a demos file: how much of the true reward inverse RL recovered.

    python3 scripts/reward-correlation.py RUN/reward/reward.safetensors DEMOS.safetensors

Reads both safetensors files itself (no numpy): the reward network's layout is
`maxent-reward-v1` (inputs (x − offset) / scale, tanh hidden layers, linear output, clipped
to ±reward_clip), the demos' is `maxent demos record`'s. Prints one JSON line.
"""
import json
import math
import struct
import sys


def read(path):
    b = open(path, "rb").read()
    n = struct.unpack("<Q", b[:8])[0]
    header = json.loads(b[8 : 8 + n])
    meta = header.pop("__metadata__", {})
    data = b[8 + n :]
    fmt = {"F32": "f", "I64": "q", "U8": "B"}
    out = {}
    for k, v in header.items():
        lo, hi = v["data_offsets"]
        c = fmt[v["dtype"]]
        out[k] = (list(struct.unpack("<%d%s" % ((hi - lo) // struct.calcsize(c), c), data[lo:hi])), v["shape"])
    return out, meta


def main():
    net, meta = read(sys.argv[1])
    demos, _ = read(sys.argv[2])
    obs, (n, od) = demos["observations"]
    act, (_, ad) = demos["actions"]
    rewards = demos["rewards"][0]
    use_action = meta.get("inputs", "state") != "state"
    clip = float(meta.get("reward_clip", "10"))
    offset, scale = net["offset"][0], net["scale"][0]
    layers = []
    i = 0
    while "layer%d.w" % i in net:
        w, (out_dim, in_dim) = net["layer%d.w" % i]
        layers.append((w, net["layer%d.b" % i][0], out_dim, in_dim))
        i += 1
    f = []
    for t in range(n):
        x = obs[t * od : (t + 1) * od] + (act[t * ad : (t + 1) * ad] if use_action else [])
        h = [(v - o) / s for v, o, s in zip(x, offset, scale)]
        if "absorbing_gamma" in meta:
            h.append(0.0)  # the absorbing-state flag: off on every real transition
        for li, (w, b, out_dim, in_dim) in enumerate(layers):
            y = [b[j] + sum(w[j * in_dim + k] * h[k] for k in range(in_dim)) for j in range(out_dim)]
            h = [math.tanh(v) for v in y] if li + 1 < len(layers) else y
        f.append(max(-clip, min(clip, h[0])))
    mf, mr = sum(f) / n, sum(rewards) / n
    cov = sum((a - mf) * (b - mr) for a, b in zip(f, rewards))
    vf = sum((a - mf) ** 2 for a in f)
    vr = sum((b - mr) ** 2 for b in rewards)
    print(json.dumps({"pearson": cov / math.sqrt(vf * vr), "transitions": n, "inputs": meta.get("inputs")}))


if __name__ == "__main__":
    main()
