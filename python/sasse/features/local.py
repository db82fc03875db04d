"""Local features through OpenCV: SIFT (default), RootSIFT, ORB, AKAZE and BRISK.

Every kind returns float32 descriptors ``(n, D)``:

* ``sift``: OpenCV SIFT, D = 128 (values as OpenCV gives them, L2 norm about 512).
* ``rootsift``: SIFT, L1-normalized then square-rooted elementwise (Arandjelovic &
  Zisserman 2012), D = 128; Euclidean distance on RootSIFT is the Hellinger kernel.
* ``orb``: OpenCV ORB, its 32 bytes unpacked to **256 bits as floats in {0, 1}**.  The
  squared Euclidean distance of two bit vectors is their Hamming distance, so k-means
  and nearest-codeword assignment on the unpacked bits respect ORB's metric, while
  codewords (bit frequencies in [0, 1]) and residuals are ordinary real vectors that
  VLAD and Fisher vectors can aggregate.
* ``akaze``: OpenCV AKAZE (MLDB descriptor, 61 bytes) unpacked the same way, D = 488
  (the last 2 bits of OpenCV's 486-bit string are always 0).
* ``brisk``: OpenCV BRISK (64 bytes) unpacked, D = 512.
* ``rootsift-map``: RootSIFT at the landmark map's SIFT contrast threshold 0.01 (more,
  weaker keypoints than OpenCV's 0.04), D = 128.
* ``rootsift-map-clahe``: ``rootsift-map`` on the grey image after the ``"clahe"``
  contrast normalisation (below), robust to exposure, D = 128.

None needs learned weights.  SIFT and ORB are in every OpenCV; AKAZE and BRISK are in
OpenCV 4's main module and in opencv-contrib 5 (OpenCV 5.x's main package dropped them):
where absent, ``LocalFeatures("akaze")`` raises :class:`FeatureUnavailableError`
(:func:`available_kinds` lists what this OpenCV has).  Scale knobs:
``orb_levels`` (ORB), ``octaves`` (the others) and ``downscale`` (every kind: the image
is shrunk before detection).

Contrast normalisation (``contrast``, every kind): SIFT's contrast threshold and the
other detectors' thresholds are absolute grey-level differences, so a dark, low-contrast
image (dusk, under-exposure) loses most of its keypoints.  :func:`normalize_contrast`
maps the grey image, before detection, to a fixed contrast (see :data:`CONTRAST_MODES`),
which makes the thresholds relative to the image's contrast; the descriptors
(gradient histograms normalised to unit length, binary intensity comparisons) are
invariant to such an affine change, and only the detection sees it.

Images are paths or numpy arrays: 2-D grayscale, or H x W x 3 (BGR, as ``cv2.imread``
gives) / H x W x 4 (BGRA) colour, converted to grayscale with ``cv2.cvtColor``.  uint8
is used as is, uint16 is scaled by 1/257, float images are taken as [0, 1].  An image
with no keypoints gives ``(0, D)``.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from sasse import _core

__all__ = ["LOCAL_KINDS", "KIND_TABLE", "LOCAL_DIMS", "PACKED_BYTES", "DOWNSCALES", "FeatureUnavailableError", "available_kinds",
           "CONTRAST_MODES", "normalize_contrast",
           "LocalFeatures", "ImageReadError", "read_image", "to_gray",
           "DEFAULT_MAX_PIXELS", "max_image_pixels"]

#: The kinds this module extracts; ``rootsift-map`` is RootSIFT at the landmark map's
#: contrast threshold (0.01), the one extraction a query shares between its global
#: descriptor and the map's matcher; ``rootsift-map-clahe`` the same after the "clahe"
#: contrast normalisation (the table's ``contrast`` column).
LOCAL_KINDS = ("sift", "rootsift", "orb", "akaze", "brisk", "rootsift-map", "rootsift-map-clahe")
#: The C++ local-feature table (sasse/local_features.hpp), one row per extractor setting:
#: name -> row (code, dim, binary, contrast_threshold, default_octaves, octave_range).
KIND_TABLE = {row["name"]: row for row in _core.local_features()}
#: Bytes of a packed binary descriptor (OpenCV's layout), 8 bits each once unpacked.
PACKED_BYTES = {k: KIND_TABLE[k]["dim"] // 8 for k in LOCAL_KINDS if KIND_TABLE[k]["binary"]}
LOCAL_DIMS = {k: KIND_TABLE[k]["dim"] for k in LOCAL_KINDS}
#: Codes of the kinds in the model file (VLAD / FISH / LOCF field ``local``).
LOCAL_CODES = {k: KIND_TABLE[k]["code"] for k in LOCAL_KINDS}
#: OpenCV's default scale levels of each detector (``octaves``) and the accepted range.
DEFAULT_OCTAVES = {k: KIND_TABLE[k]["default_octaves"] for k in LOCAL_KINDS
                   if KIND_TABLE[k]["default_octaves"] is not None}
OCTAVE_RANGE = {k: tuple(KIND_TABLE[k]["octave_range"]) for k in LOCAL_KINDS
                if KIND_TABLE[k]["octave_range"] is not None}
#: Each kind's contrast normalisation before detection (the table's ``contrast`` column).
KIND_CONTRAST = {k: KIND_TABLE[k].get("contrast", "none") for k in LOCAL_KINDS}
#: Image shrink factors before detection.
DOWNSCALES = (1, 2, 4)
#: Contrast normalisations of the grey image before detection (:func:`normalize_contrast`).
CONTRAST_MODES = ("none", "std", "stretch", "clahe")
#: The "std" mode's target: mean and standard deviation in grey levels.
STD_TARGET = (128.0, 48.0)
#: The "stretch" mode's percentiles, mapped to 0 and 255.
STRETCH_PERCENTILES = (1.0, 99.0)
#: The "clahe" mode's OpenCV CLAHE clip limit and tile grid.
CLAHE_SETTINGS = (2.0, (8, 8))


def normalize_contrast(gray, mode: str = "std") -> np.ndarray:
    """A uint8 grey image ``(H, W)`` mapped to a fixed contrast before detection.

    * ``"none"``: unchanged.
    * ``"std"``: ``clip(round(m + s (x - mean) / max(std, 1)))`` with ``(m, s)`` =
      :data:`STD_TARGET` (an affine map: every detector threshold becomes relative to
      the image's standard deviation).
    * ``"stretch"``: the :data:`STRETCH_PERCENTILES` (p_lo, p_hi) percentiles to 0 and
      255, ``clip(round(255 (x - p_lo) / max(p_hi - p_lo, 1)))``.
    * ``"clahe"``: OpenCV's contrast-limited adaptive histogram equalisation
      (:data:`CLAHE_SETTINGS`), a local, non-affine map.
    """
    import cv2

    if mode not in CONTRAST_MODES:
        raise ValueError(f"contrast must be one of {CONTRAST_MODES}, got {mode!r}")
    g = np.asarray(gray)
    if g.dtype != np.uint8 or g.ndim != 2:
        raise ValueError(f"normalize_contrast needs a 2-D uint8 image, got {g.dtype} of shape {g.shape}")
    if mode == "none" or g.size == 0:
        return g
    if mode == "clahe":
        return cv2.createCLAHE(clipLimit=CLAHE_SETTINGS[0], tileGridSize=CLAHE_SETTINGS[1]).apply(g)
    if mode == "std":
        mean, std = cv2.meanStdDev(g)
        a = STD_TARGET[1] / max(float(std[0, 0]), 1.0)
        b = STD_TARGET[0] - a * float(mean[0, 0])
    else:
        hist = np.bincount(g.ravel(), minlength=256).cumsum()
        lo, hi = (int(np.searchsorted(hist, q / 100.0 * g.size)) for q in STRETCH_PERCENTILES)
        a = 255.0 / max(hi - lo, 1)
        b = -a * lo
    lut = np.clip(np.floor(a * np.arange(256) + b + 0.5), 0, 255).astype(np.uint8)
    return cv2.LUT(g, lut)


class ImageReadError(ValueError):
    """An image that cannot be read or decoded; ``.path`` names it."""

    def __init__(self, path, reason):
        super().__init__(f"{path}: cannot read image: {reason}")
        self.path = str(path)
        self.reason = reason


#: Default cap on the pixels of an image file (100 MP); ``SASSE_MAX_IMAGE_PIXELS`` in the
#: environment raises it (``sasse ... --max-image-pixels N`` sets it, so extraction
#: worker processes see it too).
DEFAULT_MAX_PIXELS = 100_000_000
#: Cap on an image file's size in bytes, checked before it is read (1 GiB).
MAX_IMAGE_FILE_BYTES = 1 << 30


def max_image_pixels() -> int:
    v = os.environ.get("SASSE_MAX_IMAGE_PIXELS")
    if v is None:
        return DEFAULT_MAX_PIXELS
    try:
        n = int(v)
    except ValueError:
        raise ValueError(f"SASSE_MAX_IMAGE_PIXELS must be a positive integer, got {v!r}") from None
    if n < 1:
        raise ValueError(f"SASSE_MAX_IMAGE_PIXELS must be a positive integer, got {v!r}")
    return n


def _header_size(data: np.ndarray):
    """(width, height) from a PNG or JPEG header without decoding, or None."""
    b = data[:1 << 16].tobytes()
    if b[:8] == b"\x89PNG\r\n\x1a\n" and len(b) >= 24 and b[12:16] == b"IHDR":
        return int.from_bytes(b[16:20], "big"), int.from_bytes(b[20:24], "big")
    if b[:2] == b"\xff\xd8":
        i = 2
        while i + 9 < len(b):
            if b[i] != 0xFF:
                return None
            marker = b[i + 1]
            if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
                i += 2
                continue
            seg = int.from_bytes(b[i + 2:i + 4], "big")
            if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
                return int.from_bytes(b[i + 7:i + 9], "big"), int.from_bytes(b[i + 5:i + 7], "big")
            i += 2 + seg
    return None


def read_image(path) -> np.ndarray:
    """Decode an image file to a grayscale uint8 array; raises :class:`ImageReadError`:
    a missing or unreadable path, a non-regular file (a FIFO is never opened: it would
    block), a file over 1 GiB, an image over :func:`max_image_pixels` (from the PNG /
    JPEG header before decoding, else after), or bytes OpenCV cannot decode."""
    import stat

    import cv2

    path = os.fspath(path)
    try:
        st = os.stat(path)
    except OSError as e:
        raise ImageReadError(path, e.strerror or str(e)) from None
    if not stat.S_ISREG(st.st_mode):
        kind = ("a directory" if stat.S_ISDIR(st.st_mode) else "a FIFO" if stat.S_ISFIFO(st.st_mode)
                else "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else "a socket")
        raise ImageReadError(path, f"not a regular file ({kind})")
    if st.st_size > MAX_IMAGE_FILE_BYTES:
        raise ImageReadError(path, f"file of {st.st_size:,} bytes exceeds the cap of {MAX_IMAGE_FILE_BYTES:,}")
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as e:
        raise ImageReadError(path, e.strerror or str(e)) from None
    if data.size == 0:
        raise ImageReadError(path, "empty file")
    cap = max_image_pixels()

    def check(w, h):
        if w * h > cap:
            raise ImageReadError(path, f"image of {w} x {h} = {w * h:,} pixels exceeds the cap of {cap:,} "
                                       f"(raise it with --max-image-pixels or SASSE_MAX_IMAGE_PIXELS)")

    wh = _header_size(data)
    if wh is not None:
        check(*wh)
    try:
        img = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE)
    except cv2.error as e:
        raise ImageReadError(path, f"OpenCV could not decode it: {str(e).strip().splitlines()[-1]}") from None
    if img is None:
        raise ImageReadError(path, "not a decodable image (corrupt or unsupported format)")
    check(img.shape[1], img.shape[0])
    return img


def to_gray(image) -> np.ndarray:
    """Grayscale uint8 view of an array image (see the module docstring for the rules)."""
    import cv2

    a = np.asarray(image)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] not in (3, 4)):
        raise ValueError(f"image must have shape (H, W), (H, W, 3) or (H, W, 4), got {a.shape}")
    if a.dtype == np.uint8:
        pass
    elif a.dtype == np.uint16:
        a = (a.astype(np.float32) / 257.0 + 0.5).astype(np.uint8)
    elif a.dtype.kind == "f":
        if not np.isfinite(a).all():
            raise ValueError("image must be finite")
        a = (np.clip(a, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    else:
        raise ValueError(f"image dtype must be uint8, uint16 or float, got {a.dtype}")
    if a.ndim == 3:
        a = cv2.cvtColor(np.ascontiguousarray(a), cv2.COLOR_BGR2GRAY if a.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    return np.ascontiguousarray(a)


def load_gray(image) -> np.ndarray:
    """A path (str / PathLike) is read from disk, an array converted."""
    if isinstance(image, (str, bytes, Path, os.PathLike)):
        return read_image(image)
    return to_gray(image)


_FACTORIES = {"akaze": "AKAZE_create", "brisk": "BRISK_create"}


class FeatureUnavailableError(ValueError):
    """A local feature kind the installed OpenCV does not provide (``.kind`` names it)."""

    def __init__(self, kind, version):
        super().__init__(f"local features {kind!r} need cv2.{_FACTORIES[kind]}, which OpenCV {version} does not "
                         f"provide (OpenCV 5 moved AKAZE and BRISK to opencv-contrib-python; OpenCV 4.x has them)")
        self.kind = kind
        self.version = version

    def __reduce__(self):               # crosses process pools intact
        return (type(self), (self.kind, self.version))


def opencv_factory(kind):
    """OpenCV's ``*_create`` of AKAZE / BRISK (main module in OpenCV 4, ``xfeatures2d`` in
    opencv-contrib 5); raises :class:`FeatureUnavailableError` when absent."""
    import cv2

    name = _FACTORIES[kind]
    for mod in (cv2, getattr(cv2, "xfeatures2d", None)):
        f = getattr(mod, name, None) if mod is not None else None
        if f is not None:
            return f
    raise FeatureUnavailableError(kind, cv2.__version__)


def available_kinds() -> tuple:
    """The kinds of :data:`LOCAL_KINDS` the installed OpenCV provides."""
    out = []
    for k in LOCAL_KINDS:
        try:
            if k in _FACTORIES:
                opencv_factory(k)
            out.append(k)
        except FeatureUnavailableError:
            pass
    return tuple(out)


class LocalFeatures:
    """Detector + descriptor of one kind, capped at ``max_features`` per image.

    Parameters
    ----------
    kind : {"sift", "rootsift", "orb", "akaze", "brisk", "rootsift-map", "rootsift-map-clahe"}, default "sift"
    max_features : int, default 1000
        Cap on keypoints per image (the strongest are kept: SIFT's and ORB's
        ``nfeatures``; AKAZE and BRISK keypoints sorted by response).  0 means no cap
        (not for ORB, which needs a positive cap).
    orb_levels : int, default 8
        ORB's pyramid levels (``nlevels``; OpenCV's default 8).  Fewer levels are
        faster (4 levels: about 30% less time at 640 x 480) and less scale invariant.
        Must stay 8 for the other kinds (not used by them).
    octaves : int or None, default None
        Scale levels of the other detectors, None for OpenCV's default: SIFT/RootSIFT
        ``nOctaveLayers`` (layers per octave, default 3, in [1, 8]), AKAZE ``nOctaves``
        (default 4, in [1, 8]), BRISK ``octaves`` (default 3, in [0, 8]).  Must be None
        for ORB (``orb_levels`` is its knob).
    downscale : {1, 2, 4}, default 1
        The grayscale image is shrunk by this factor (``cv2.resize``, area averaging)
        before detection: 640 x 480 becomes 320 x 240 at 2.
    contrast : {"none", "std", "stretch", "clahe"} or None, default None
        Contrast normalisation of the (shrunk) grey image before detection
        (:func:`normalize_contrast`); None: the kind's own (:data:`KIND_CONTRAST`,
        "clahe" for ``rootsift-map-clahe``, else "none").  A model file records the kind
        only: a file's features are normalised when its kind says so.
    """

    def __init__(self, kind: str = "sift", max_features: int = 1000, orb_levels: int = 8, octaves=None,
                 downscale: int = 1, contrast=None):
        if kind not in LOCAL_KINDS:
            raise ValueError(f"kind must be one of {LOCAL_KINDS}, got {kind!r}")
        if isinstance(max_features, bool) or not isinstance(max_features, (int, np.integer)) or max_features < 0:
            raise ValueError(f"max_features must be an integer >= 0, got {max_features!r}")
        if kind == "orb" and max_features == 0:
            raise ValueError("max_features must be > 0 for orb, got 0")
        if isinstance(orb_levels, bool) or not isinstance(orb_levels, (int, np.integer)) or not 1 <= orb_levels <= 32:
            raise ValueError(f"orb_levels must be an integer in [1, 32], got {orb_levels!r}")
        if kind != "orb" and orb_levels != 8:
            raise ValueError(f"orb_levels applies to orb only; must be 8 for {kind}, got {orb_levels}")
        if octaves is not None:
            lo, hi = OCTAVE_RANGE.get(kind, (None, None))
            if lo is None:
                raise ValueError(f"octaves does not apply to {kind} (use orb_levels); must be None, got {octaves!r}")
            if isinstance(octaves, bool) or not isinstance(octaves, (int, np.integer)) or not lo <= octaves <= hi:
                raise ValueError(f"octaves must be an integer in [{lo}, {hi}] for {kind}, got {octaves!r}")
        if isinstance(downscale, bool) or downscale not in DOWNSCALES:
            raise ValueError(f"downscale must be one of {DOWNSCALES}, got {downscale!r}")
        if contrast is None:
            contrast = KIND_CONTRAST[kind]
        if not isinstance(contrast, str) or contrast not in CONTRAST_MODES:
            raise ValueError(f"contrast must be one of {CONTRAST_MODES} or None, got {contrast!r}")
        if kind in _FACTORIES:
            opencv_factory(kind)        # FeatureUnavailableError now, not in an extraction worker
        self.kind = kind
        self.max_features = int(max_features)
        self.orb_levels = int(orb_levels)
        self.octaves = None if octaves is None or int(octaves) == DEFAULT_OCTAVES[kind] else int(octaves)
        self.downscale = int(downscale)
        self.contrast = contrast
        self._detector = None

    @property
    def dim(self) -> int:
        return LOCAL_DIMS[self.kind]

    @property
    def binary(self) -> bool:
        """Binary descriptors (ORB, AKAZE, BRISK): packed bytes, unpacked to {0, 1} floats."""
        return self.kind in PACKED_BYTES

    @property
    def default_scales(self) -> bool:
        """True when octaves and downscale are OpenCV's / 1 (the VLAD section alone
        describes the features; otherwise the model file also holds a ``LOCF`` section)."""
        return self.octaves is None and self.downscale == 1

    def params(self) -> dict:
        p = {"kind": self.kind, "max_features": self.max_features, "orb_levels": self.orb_levels}
        if not self.default_scales:      # absent at the defaults: older caches and files keep their keys
            p.update(octaves=self.octaves, downscale=self.downscale)
        if self.contrast != KIND_CONTRAST[self.kind]:     # absent at the kind's own
            p["contrast"] = self.contrast
        return p

    def __repr__(self):
        extra = (f", orb_levels={self.orb_levels}" if self.kind == "orb" else "") + \
            (f", octaves={self.octaves}" if self.octaves is not None else "") + \
            (f", downscale={self.downscale}" if self.downscale != 1 else "") + \
            (f", contrast={self.contrast!r}" if self.contrast != KIND_CONTRAST[self.kind] else "")
        return f"LocalFeatures(kind={self.kind!r}, max_features={self.max_features}{extra})"

    def __getstate__(self):             # OpenCV detectors do not pickle; rebuilt lazily
        return {**self.params(), "octaves": self.octaves, "downscale": self.downscale, "contrast": self.contrast}

    def __setstate__(self, state):
        self.__init__(**state)

    def _get_detector(self):
        if self._detector is None:
            import cv2

            o = DEFAULT_OCTAVES.get(self.kind) if self.octaves is None else self.octaves
            if self.kind == "orb":
                self._detector = cv2.ORB_create(nfeatures=self.max_features, nlevels=self.orb_levels)
            elif self.kind == "akaze":
                self._detector = opencv_factory("akaze")(nOctaves=o)
            elif self.kind == "brisk":
                self._detector = opencv_factory("brisk")(octaves=o)
            else:
                self._detector = cv2.SIFT_create(nfeatures=self.max_features, nOctaveLayers=o,
                                                 contrastThreshold=KIND_TABLE[self.kind]["contrast_threshold"])
        return self._detector

    def prepare(self, gray) -> np.ndarray:
        """The grayscale image the detector sees: shrunk by ``downscale``, then
        contrast-normalised (``contrast``)."""
        import cv2

        if self.downscale != 1:
            h, w = gray.shape[:2]
            gray = cv2.resize(gray, (max(1, w // self.downscale), max(1, h // self.downscale)),
                              interpolation=cv2.INTER_AREA)
        return normalize_contrast(gray, self.contrast)

    def detect(self, gray) -> list:
        """Keypoints of a prepared image (:meth:`prepare`), strongest ``max_features``;
        for timing the detector alone (:meth:`compute_compact` does the whole)."""
        kps = self._get_detector().detect(gray, None)
        return self._strongest(kps)

    def _strongest(self, kps):
        if self.kind in ("akaze", "brisk") and self.max_features and len(kps) > self.max_features:
            order = sorted(range(len(kps)), key=lambda i: -kps[i].response)     # stable: ties keep order
            kps = [kps[i] for i in order[:self.max_features]]
        return kps

    def _detect_and_describe(self, gray):
        det = self._get_detector()
        if self.kind in ("akaze", "brisk"):
            kps = self.detect(gray)
            if not kps:
                return None
            return det.compute(gray, kps)[1]
        return det.detectAndCompute(gray, None)[1]

    def compute(self, image) -> np.ndarray:
        """Descriptors ``(n, D)`` float32 of an image (path or array); ``(0, D)`` if none."""
        return self.expand(self.compute_compact(image))

    def expand(self, compact) -> np.ndarray:
        """float32 ``(n, D)`` from :meth:`compute_compact` output (ORB: unpack the bits)."""
        if self.binary:
            B = PACKED_BYTES[self.kind]
            return np.unpackbits(np.asarray(compact, np.uint8).reshape(-1, B), axis=1).astype(np.float32)
        return compact

    def compute_compact(self, image) -> np.ndarray:
        """As :meth:`compute`, but binary descriptors stay packed (``(n, B)`` uint8, B =
        32 ORB, 61 AKAZE, 64 BRISK: 32x smaller): what extraction workers send back and
        what the cache stores."""
        return self.finish(self._detect_and_describe(self.prepare(load_gray(image))))

    def keypoints_and_descriptors(self, image) -> tuple:
        """``(keypoints (n, 2) float64, descriptors (n, D) float32)`` of an image (path or
        array): keypoints in the pixels of the image as given (OpenCV's convention, the
        centre of the top-left pixel at (0, 0); with ``downscale`` s, ``(u + 0.5) s - 0.5``),
        descriptors as :meth:`compute` gives them, row for row."""
        gray = self.prepare(load_gray(image))
        det = self._get_detector()
        if self.kind in ("akaze", "brisk"):
            kps = self.detect(gray)
            kps, desc = det.compute(gray, kps) if kps else ((), None)
        else:
            kps, desc = det.detectAndCompute(gray, None)
        desc = self.expand(self.finish(desc))
        kp = np.array([k.pt for k in kps[:len(desc)]], np.float64).reshape(-1, 2)
        if self.downscale != 1:
            kp = (kp + 0.5) * self.downscale - 0.5
        return kp, desc

    def finish(self, desc) -> np.ndarray:
        """OpenCV's descriptor array (or None) to :meth:`compute_compact`'s layout."""
        if self.binary:
            B = PACKED_BYTES[self.kind]
            return np.zeros((0, B), np.uint8) if desc is None else np.ascontiguousarray(desc, np.uint8).reshape(-1, B)
        if desc is None or len(desc) == 0:
            return np.zeros((0, self.dim), np.float32)
        desc = desc.astype(np.float32)
        if self.max_features and len(desc) > self.max_features:
            # SIFT may return a few more than nfeatures (ties in response)
            desc = desc[:self.max_features]
        if self.kind in ("rootsift", "rootsift-map", "rootsift-map-clahe"):
            desc /= np.maximum(desc.sum(axis=1, keepdims=True), np.float32(1e-12))
            np.sqrt(desc, out=desc)
        return np.ascontiguousarray(desc)
