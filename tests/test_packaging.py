"""Behaviour that depends on the installed dependency versions (see docs/install.md)."""
import cv2
import numpy as np

from sasse.datasets import render


def test_textures_load_without_their_icc_profile_and_with_the_same_pixels():
    # chelsea.png / astronaut.png hold an iCCP chunk that OpenCV 4.x's libpng warns about on
    # stderr (found by `nox -s minimum_versions`); stripping it must not change a pixel.
    stripped = 0
    for name in render.TEXTURES:
        path = render.texture_dir() / name
        raw = path.read_bytes()
        clean = render._without_iccp(raw)
        if raw.startswith(b"\x89PNG"):
            assert b"iCCP" not in clean[:4096]
            stripped += len(raw) != len(clean)
        else:
            assert clean == raw
        want = cv2.imread(str(path), cv2.IMREAD_COLOR)
        got = cv2.imdecode(np.frombuffer(clean, np.uint8), cv2.IMREAD_COLOR)
        np.testing.assert_array_equal(got, want)
    assert stripped >= 1   # the case the function exists for is in the texture set
