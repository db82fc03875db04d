"""Photometric variants of query images: the same scene under other light and optics.

Each transform takes a uint8 image (H x W grayscale or H x W x 3 / 4 colour) and
returns a uint8 image of the same shape; the noisy one is deterministic for a seed.

* :func:`gamma`: ``out = floor(255 (x / 255) ** g + 1/2)`` (g > 1 darkens the mid-tones).
* :func:`dusk`: a darker exposure, a steeper tone curve and sensor noise,
  ``out = clip(round(255 e (x / 255) ** g + n))`` with ``n ~ N(0, noise_sigma^2)`` grey
  levels per pixel (and channel).
* :func:`blur`: Gaussian blur of ``sigma`` pixels, kernel radius ``ceil(3 sigma)``,
  OpenCV's default border (reflect-101).
* :func:`jpeg`: an encode / decode round trip through OpenCV's JPEG at ``quality``.

:func:`write_variant` writes a variant copy of a dataset's frames into another folder
with the same layout (poses, depth and the root's split / intrinsics files copied), so
that the variant is queried exactly like the native frames.  Variants are named by
strings: ``"dusk"``, ``"dusk:0.4,1.3"`` (exposure, gamma[, noise_sigma]), ``"blur:1.5"``,
``"jpeg:30"``, ``"gamma:0.6"``, and ``"native"`` (the image unchanged).
"""
from __future__ import annotations

import math
import os
import shutil
from pathlib import Path

import numpy as np

__all__ = ["gamma", "dusk", "blur", "jpeg", "VARIANTS", "parse_variant", "apply_variant", "write_variant",
           "DUSK_NOISE_SIGMA"]

#: Default sensor noise of :func:`dusk`, grey levels (standard deviation).
DUSK_NOISE_SIGMA = 2.0


def _check_image(img) -> np.ndarray:
    a = np.asarray(img)
    if a.dtype != np.uint8:
        raise ValueError(f"image must be uint8, got {a.dtype}")
    if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] not in (1, 3, 4)) or a.size == 0:
        raise ValueError(f"image must have shape (H, W), (H, W, 3) or (H, W, 4), got {a.shape}")
    return a


def _positive(name, v):
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v) \
            or v <= 0:
        raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
    return float(v)


def _tone(a, exposure, g):
    lut = np.clip(np.floor(255.0 * exposure * (np.arange(256) / 255.0) ** g + 0.5), 0, 255).astype(np.uint8)
    return lut[a]


def gamma(img, g: float) -> np.ndarray:
    """``round(255 (x / 255) ** g)`` per pixel."""
    a = _check_image(img)
    return _tone(a, 1.0, _positive("gamma", g))


def dusk(img, exposure: float = 0.3, gamma: float = 1.4, noise_sigma: float = DUSK_NOISE_SIGMA,
         seed: int = 0) -> np.ndarray:
    """``clip(round(255 exposure (x / 255) ** gamma + n))``, ``n ~ N(0, noise_sigma^2)``
    (from ``numpy.random.default_rng(seed)``; ``noise_sigma`` 0: no noise)."""
    a = _check_image(img)
    e, g = _positive("exposure", exposure), _positive("gamma", gamma)
    if isinstance(noise_sigma, bool) or not isinstance(noise_sigma, (int, float, np.integer, np.floating)) \
            or not math.isfinite(noise_sigma) or noise_sigma < 0:
        raise ValueError(f"noise_sigma must be a finite number >= 0, got {noise_sigma!r}")
    y = 255.0 * e * (a / 255.0) ** g
    if noise_sigma > 0:
        y = y + np.random.default_rng(seed).normal(0.0, float(noise_sigma), a.shape)
    return np.clip(np.floor(y + 0.5), 0, 255).astype(np.uint8)


def blur(img, sigma: float) -> np.ndarray:
    """Gaussian blur of standard deviation ``sigma`` pixels (radius ``ceil(3 sigma)``)."""
    import cv2

    a = _check_image(img)
    s = _positive("sigma", sigma)
    k = 2 * int(math.ceil(3 * s)) + 1
    return cv2.GaussianBlur(a, (k, k), sigmaX=s, sigmaY=s, borderType=cv2.BORDER_REFLECT_101).reshape(a.shape)


def jpeg(img, quality: int) -> np.ndarray:
    """The image after a JPEG encode / decode round trip at ``quality`` (1-100)."""
    import cv2

    a = _check_image(img)
    if isinstance(quality, bool) or not isinstance(quality, (int, np.integer)) or not 1 <= quality <= 100:
        raise ValueError(f"quality must be an integer in [1, 100], got {quality!r}")
    src = a[:, :, 0] if a.ndim == 3 and a.shape[2] == 1 else a
    if src.ndim == 3 and src.shape[2] == 4:
        src = src[:, :, :3]
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(src), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("OpenCV could not encode the image as JPEG")
    out = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    if a.ndim == 3 and a.shape[2] == 4:
        out = np.concatenate([out, a[:, :, 3:]], axis=2)
    return out.reshape(a.shape)


#: Variant name -> (function, its parameters in the order of ``name:v1,v2``).
VARIANTS = {
    "native": (lambda img, seed=0: _check_image(img).copy(), ()),
    "dusk": (dusk, ("exposure", "gamma", "noise_sigma")),
    "blur": (blur, ("sigma",)),
    "jpeg": (jpeg, ("quality",)),
    "gamma": (gamma, ("g",)),
}
_REQUIRED = {"blur": 1, "jpeg": 1, "gamma": 1, "dusk": 0, "native": 0}


def parse_variant(spec: str):
    """``"blur:1.5"`` -> ``("blur", {"sigma": 1.5})``; ValueError naming the spec."""
    if not isinstance(spec, str):
        raise ValueError(f"a variant must be a string such as 'blur:1.5', got {spec!r}")
    name, _, args = spec.partition(":")
    name = name.strip()
    if name not in VARIANTS:
        raise ValueError(f"unknown variant {name!r} in {spec!r}; expected one of {', '.join(VARIANTS)}")
    keys = VARIANTS[name][1]
    vals = [v.strip() for v in args.split(",")] if args.strip() else []
    if not _REQUIRED[name] <= len(vals) <= len(keys):
        want = ", ".join(keys) or "no parameters"
        raise ValueError(f"variant {spec!r}: {name} takes {want}, got {len(vals)} value(s)")
    params = {}
    for k, v in zip(keys, vals):
        try:
            params[k] = int(v) if k == "quality" else float(v)
        except ValueError:
            raise ValueError(f"variant {spec!r}: {k} must be a number, got {v!r}") from None
    return name, params


def apply_variant(img, spec: str, seed: int = 0) -> np.ndarray:
    """The variant ``spec`` (see :func:`parse_variant`) of one uint8 image."""
    name, params = parse_variant(spec)
    fn = VARIANTS[name][0]
    if name in ("dusk", "native"):
        return fn(img, seed=seed, **params)
    return fn(img, **params)


def write_variant(root, out, spec: str, image_paths, *, seed: int = 0, overwrite: bool = False) -> list:
    """Write the variant ``spec`` of ``image_paths`` (files under ``root``) to the same
    relative paths under ``out``, as lossless PNG data under the original names; each
    frame's ``*.pose.txt`` and ``*.depth.png`` siblings and the root's ``*.txt`` files
    (splits, intrinsics) are copied.  Frame ``i`` gets noise seed ``(seed, i)``.
    Returns the written image paths.  An existing different file is an error unless
    ``overwrite``; ``out`` must not be ``root``."""
    import cv2

    root, out = Path(root).resolve(), Path(out).resolve()
    parse_variant(spec)
    if out == root:
        raise ValueError(f"out must differ from root, got {out}")
    out.mkdir(parents=True, exist_ok=True)
    for f in root.glob("*.txt"):
        shutil.copyfile(f, out / f.name)
    written = []
    for i, p in enumerate(image_paths):
        p = Path(p).resolve()
        try:
            rel = p.relative_to(root)
        except ValueError:
            raise ValueError(f"{p}: not under the dataset root {root}") from None
        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if img is None or img.dtype != np.uint8:
            raise ValueError(f"{p}: not a readable 8-bit image")
        dst = out / rel
        if dst.exists() and not overwrite:
            raise FileExistsError(f"{dst}: exists (pass overwrite=True to replace it)")
        dst.parent.mkdir(parents=True, exist_ok=True)
        v = apply_variant(img, spec, seed=int(np.random.SeedSequence([seed, i]).generate_state(1)[0]))
        ok, buf = cv2.imencode(".png", v)
        if not ok:
            raise ValueError(f"{dst}: OpenCV could not encode the variant")
        tmp = dst.with_name(dst.name + ".tmp")
        buf.tofile(str(tmp))
        os.replace(tmp, dst)
        stem = p.name.split(".")[0]
        for suffix in (".pose.txt", ".depth.png"):
            s = p.with_name(stem + suffix)
            if s.is_file():
                shutil.copyfile(s, dst.with_name(stem + suffix))
        written.append(dst)
    return written
