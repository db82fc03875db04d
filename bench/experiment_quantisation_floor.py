"""The thermometer code's quantisation floor: pose errors with PERFECT bits.

Each component is written as its level round((v - lo) / (hi - lo) b) over the training
range [lo, hi]; decoding perfect bits gives lo + (hi - lo) level / b, so no regressor
can do better than this.  Measured on the trajectories (poses only, no images) of the
two built-in scenes, with the training range of their training sequences and the test
sequence clamped into it, and on an outdoor-sized span (a synthetic 150 x 60 m walk).

    python bench/experiment_quantisation_floor.py
"""
from __future__ import annotations

import numpy as np

from sasse import codec
from sasse._reference import codec as refcodec
from sasse.datasets import render as rd
from sasse.evaluation import pose_errors


def scene_poses(name, seed=0, n_seq=4, frames=250):
    """Training and test poses of the scene as ``render_dataset`` renders it (the last
    sequence is the test)."""
    room = rd.scene_spec(name).make(seed=seed)
    P = [rd.sequence_trajectory(name, room, seed, s, n_seq, frames)[0] for s in range(1, n_seq + 1)]
    return np.concatenate(P[:-1]), P[-1]


def outdoor_poses(seed=0, n=1000):
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, n)
    pos = np.c_[150 * t, 60 * np.sin(3 * t) ** 2, 1.7 + 0.1 * rng.standard_normal(n)]
    q = rng.standard_normal((n, 4)) * [4, 0.2, 0.2, 1]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    P = np.c_[q, pos]
    return P[::2], P[1::2]


def floor(Ptr, Pte, b):
    lo, hi = Ptr.min(0), Ptr.max(0)
    Y = codec.encode(np.clip(Pte, lo, hi), "thermometer", b, lo, hi)
    V = refcodec.decode_bits(refcodec.scores_to_bits(Y.astype(float)), "thermometer", b, lo, hi)
    q = V[:, :4] / np.linalg.norm(V[:, :4], axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    t, r = pose_errors(np.c_[q, V[:, 4:]], Pte)
    return (hi - lo)[4:] / b, t, r


def main():
    print("| scene | training span x, y, z (m) | b | step x, y, z (cm) | median t (cm) | median r (°) | max t (cm) |")
    print("|---|---|---|---|---|---|---|")
    for name, (Ptr, Pte) in (("room", scene_poses("room")), ("hall", scene_poses("hall")),
                             ("outdoor walk 150 x 60 m", outdoor_poses())):
        span = np.ptp(Ptr[:, 4:], axis=0)
        for b in (16, 32, 64):
            step, t, r = floor(Ptr, Pte, b)
            print(f"| {name} | {', '.join(f'{v:.1f}' for v in span)} | {b} | "
                  f"{', '.join(f'{100 * v:.1f}' for v in step)} | {100 * np.median(t):.1f} | "
                  f"{np.median(r):.2f} | {100 * t.max():.1f} |")


if __name__ == "__main__":
    main()
