"""Demo-scene rendering speed at 640 x 480 (target: at least 30 frames/s).

Run: python -m pytest bench --benchmark-only
"""
import numpy as np
import pytest

from sasse.datasets import render as rd
from sasse.pose import quat_to_rotmat


@pytest.fixture(scope="module")
def room_and_poses():
    room = rd.make_room(seed=0)
    return room, rd.trajectory(room, 120, seed=1)


def test_render_640x480_frame(benchmark, room_and_poses):
    room, P = room_and_poses
    poses = [(quat_to_rotmat(p[:4]), p[4:]) for p in P]
    it = iter(range(10**9))

    def one():
        R, C = poses[next(it) % len(poses)]
        return rd.render(room, R, C)

    img = benchmark(one)
    assert img.shape == (480, 640, 3) and img.mean() > 10
