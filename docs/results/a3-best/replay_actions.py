#!/usr/bin/env python3
"""Mean and spread of the actions in a checkpoint's replay buffer, per action dimension.

    python3 replay_actions.py <checkpoint dir> dims  <from-to> [<from-to> ...]
    python3 replay_actions.py <checkpoint dir> gated [episodes per row, default 20]

`dims` prints, for each window of transitions (buffer slots = training steps while the buffer
has not wrapped), each dimension's mean +- std. `gated` prints the DMP dimensions (14-25) of the
transitions where the DMP gate (the last observation component) is 1, i.e. the DMP parameters
the behaviour policy proposed at the first step of each episode Algorithm 1 left free.
Reads `replay.safetensors` with the standard library only (header length, JSON header, raw
little-endian data), so it needs neither numpy nor torch.
"""
import array
import json
import math
import os
import struct
import sys

ACTION_DIM = 26
NAMES = (["ap_x", "ap_y", "ap_z", "ap_rx", "ap_ry", "ap_rz", "Kp_pos", "Kp_force"]
         + ["S_x", "S_y", "S_z", "S_rx", "S_ry", "S_rz"]
         + [f"C_t{i}" for i in range(6)] + [f"omega{i}" for i in range(6)])


def load(path):
    with open(path, "rb") as f:
        (n,) = struct.unpack("<Q", f.read(8))
        header = json.loads(f.read(n))
        data = f.read()
    out = {}
    for key, v in header.items():
        if key == "__metadata__":
            continue
        a, b = v["data_offsets"]
        arr = array.array({"F32": "f", "F64": "d"}[v["dtype"]])
        arr.frombytes(data[a:b])
        out[key] = (v["shape"], arr)
    return out


def mean_std(values):
    m = sum(values) / len(values)
    return m, math.sqrt(sum((x - m) ** 2 for x in values) / len(values))


def main():
    ckpt, mode = sys.argv[1], sys.argv[2]
    buf = load(os.path.join(ckpt, "replay.safetensors"))
    (obs_shape, obs), (_, act) = buf["obs"], buf["actions"]
    obs_dim = obs_shape[-1] if len(obs_shape) > 1 else len(obs) // (len(act) // ACTION_DIM)
    n = len(act) // ACTION_DIM
    if mode == "dims":
        windows = [tuple(map(int, w.split("-"))) for w in sys.argv[3:]]
        print("dim       " + "  ".join(f"{a:>6}-{b:<7}" for a, b in windows))
        for j in range(ACTION_DIM):
            cells = []
            for a, b in windows:
                m, s = mean_std([act[i * ACTION_DIM + j] for i in range(a, min(b, n))])
                cells.append(f"{m:+.3f}+-{s:.3f}")
            print(f"{NAMES[j]:<9} " + "  ".join(cells))
    elif mode == "gated":
        per_row = int(sys.argv[3]) if len(sys.argv) > 3 else 20
        gated = [i for i in range(n) if obs[i * obs_dim + obs_dim - 1] > 0.5]
        print(f"{len(gated)} gated transitions of {n}")
        for k in range(0, len(gated), per_row):
            g = gated[k:k + per_row]
            stats = [mean_std([act[i * ACTION_DIM + 14 + j] for i in g]) for j in range(12)]
            means = " ".join(f"{m:+.2f}" for m, _ in stats)
            spread = sum(s for _, s in stats) / 12
            print(f"steps {g[0]:>6}-{g[-1]:<6} mean {means} | mean std {spread:.2f}")
    else:
        sys.exit(f"unknown mode {mode!r}: dims or gated")


if __name__ == "__main__":
    main()
