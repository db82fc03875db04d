"""The built-in scenes, textured and rendered on the CPU, written as 7-Scenes.

Two scenes (:data:`SCENES`), every surface textured with a real photograph from the
images that ship inside the installed scikit-image package (``skimage/data``: nothing is
fetched):

- ``room`` (the demo scene): a 6 x 5 x 3 m room (walls, floor, ceiling), a few boxes and
  posters; a handheld walk around its centre looking outwards (:func:`trajectory`).
- ``hall``: a 24 x 12 x 4 m hall, walls in 4 m panels of their own texture, a tiled
  floor, two rows of pillars and free-standing boards, with a different texture set
  (the images the room does not use, face mosaics from scikit-image's LFW subset, and
  cropped, flipped and recoloured variants of the others); a walk along a loop around
  the pillars with the camera turning over the whole yaw circle (:func:`hall_trajectory`).  Each planar surface is
drawn with the homography ``H = K R_w2c [U/w_px, V/h_px, O - C]`` that maps its texture
pixels to the image; clipping at the near plane and a per-pixel z-buffer (the depth of
each surface is analytic) give correct occlusion.  Camera axes are OpenCV's (x right,
y down, z forward); world z is up; poses are camera-to-world, camera centre in metres.

Trajectories are handheld-like at 30 Hz: smooth sums of sinusoids for the position,
yaw sweeps, small pitch and roll.  Frames get photometric variation (exposure,
Gaussian noise, mild blur).  Each sequence also gets visual-odometry relative poses
with noise (``vo.txt``), for pose-graph refinement.
"""
from __future__ import annotations

import functools
import importlib.util
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from sasse.pose import quat_to_rotmat, rotmat_to_quat

__all__ = ["Plane", "Room", "make_room", "make_hall", "camera_rotation", "project", "render", "trajectory",
           "hall_trajectory", "render_dataset", "DEFAULT_K", "DEPTH_INVALID", "depth_to_png", "texture_dir", "SCENES",
           "Scene", "scene_spec", "sequence_trajectory", "render_camera", "CAMERA_FILE"]

WIDTH, HEIGHT = 640, 480
#: Bumped whenever the same arguments would render different pixels or poses, so that
#: caches keyed by it (``sasse experiment ... demo``) are not reused across renderers.
#: 2: per-frame noise streams and one noise draw per pixel (sasse 0.2.0).
RENDER_VERSION = 2
#: Intrinsics of the demo camera (7-Scenes-like, 640 x 480).
DEFAULT_K = np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]])
NEAR = 0.05
#: render_dataset starts one worker process per this many frames (at most n_jobs).
MIN_FRAMES_PER_PROCESS = 32

# (page.png is left out: its ICC profile makes libpng print a warning on every load.)
TEXTURES = ["brick.png", "coffee.png", "chelsea.png", "astronaut.png", "rocket.jpg",
            "motorcycle_left.png", "gravel.png", "grass.png", "camera.png", "coins.png",
            "motorcycle_right.png", "hubble_deep_field.jpg", "retina.jpg", "moon.png", "ihc.png", "text.png"]


def texture_dir() -> Path:
    """Folder of scikit-image's bundled sample images."""
    spec = importlib.util.find_spec("skimage")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError("the demo scene needs scikit-image's bundled images: pip install scikit-image")
    return Path(list(spec.submodule_search_locations)[0]) / "data"


def _without_iccp(data: bytes) -> bytes:
    """A PNG file's bytes without its iCCP (ICC profile) chunks; other files unchanged.

    chelsea.png and astronaut.png carry a profile that the libpng of OpenCV 4.x wheels
    reports on stderr ("iCCP: known incorrect sRGB profile") at every load; OpenCV ignores
    profiles, so the decoded pixels are the same.  Chunks: length, type, data, CRC."""
    sig = b"\x89PNG\r\n\x1a\n"
    if not data.startswith(sig):
        return data
    out, pos = [sig], len(sig)
    while pos + 8 <= len(data):
        length = int.from_bytes(data[pos:pos + 4], "big")
        end = pos + 12 + length
        if data[pos + 4:pos + 8] != b"iCCP":
            out.append(data[pos:end])
        pos = end
    return b"".join(out)


def _texture(name: str) -> np.ndarray:
    path = texture_dir() / name
    img = cv2.imdecode(np.frombuffer(_without_iccp(path.read_bytes()), np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise RuntimeError(f"{path}: cannot read texture image")
    scale = 512.0 / max(img.shape[:2])   # bounded texture size keeps warping cache-friendly
    if scale < 1:
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    return img


@dataclass
class Plane:
    """A textured parallelogram ``P(u, v) = origin + u U + v V``, u, v in [0, 1]."""

    origin: np.ndarray
    U: np.ndarray
    V: np.ndarray
    texture: np.ndarray

    def corners(self) -> np.ndarray:
        return np.stack([self.origin, self.origin + self.U, self.origin + self.U + self.V, self.origin + self.V])


@dataclass
class Room:
    planes: list
    bounds: tuple       # ((xmin, ymin, zmin), (xmax, ymax, zmax)) of the room interior


def _box(center, size, textures):
    cx, cy, cz = center
    sx, sy, sz = size
    o = np.array([cx - sx / 2, cy - sy / 2, cz - sz / 2])
    X, Y, Z = np.array([sx, 0, 0.0]), np.array([0, sy, 0.0]), np.array([0, 0, sz])
    faces = [(o, X, Z), (o + Y, Z, X), (o, Z, Y), (o + X, Y, Z), (o + Z, X, Y)]  # 4 sides + top
    return [Plane(a, b, c, textures[i % len(textures)]) for i, (a, b, c) in enumerate(faces)]


def make_room(width: float = 6.0, depth: float = 5.0, height: float = 3.0, seed: int = 0) -> Room:
    """The demo room: 4 walls, floor, ceiling, 3 boxes and 4 posters (photographs)."""
    rng = np.random.default_rng(seed)
    tex = [_texture(n) for n in TEXTURES]
    order = rng.permutation(len(tex))
    t = [tex[i] for i in order]
    W, D, H = width, depth, height
    p = [
        Plane(np.array([0, 0, 0.0]), np.array([W, 0, 0.0]), np.array([0, 0, H]), t[0]),        # y = 0 wall
        Plane(np.array([W, D, 0.0]), np.array([-W, 0, 0.0]), np.array([0, 0, H]), t[1]),      # y = D wall
        Plane(np.array([0, D, 0.0]), np.array([0, -D, 0.0]), np.array([0, 0, H]), t[2]),      # x = 0 wall
        Plane(np.array([W, 0, 0.0]), np.array([0, D, 0.0]), np.array([0, 0, H]), t[3]),       # x = W wall
        Plane(np.array([0, 0, 0.0]), np.array([W, 0, 0.0]), np.array([0, D, 0.0]), t[4]),     # floor
        Plane(np.array([0, 0, H]), np.array([W, 0, 0.0]), np.array([0, D, 0.0]), t[5]),       # ceiling
    ]
    p += _box((1.2, 1.0, 0.4), (0.8, 0.6, 0.8), t[6:9])
    p += _box((W - 1.0, D - 1.2, 0.5), (0.7, 0.9, 1.0), t[9:12])
    p += _box((W * 0.6, 0.8, 0.3), (1.0, 0.5, 0.6), t[12:15])
    eps = 0.01
    p += [
        Plane(np.array([1.0, eps, 1.2]), np.array([1.2, 0, 0.0]), np.array([0, 0, 0.9]), t[15]),
        Plane(np.array([W - eps, 1.5, 1.0]), np.array([0, 1.4, 0.0]), np.array([0, 0, 1.0]), t[1]),
        Plane(np.array([eps, D - 1.0, 1.1]), np.array([0, -1.6, 0.0]), np.array([0, 0, 1.1]), t[3]),
        Plane(np.array([W - 2.0, D - eps, 1.3]), np.array([-1.3, 0, 0.0]), np.array([0, 0, 0.8]), t[7]),
    ]
    return Room(p, ((0.0, 0.0, 0.0), (W, D, H)))


#: Images of ``skimage/data`` the room does not use, for the hall.
HALL_ORIGINALS = ["cell.png", "clock_motion.png", "color.png", "horse.png", "logo.png", "phantom.png"]


def _variant(img: np.ndarray, rng) -> np.ndarray:
    """A different-looking texture from a photograph: a random half-size crop, flipped
    and/or turned, recoloured (a colour map of its grey levels, or a hue rotation)."""
    h, w = img.shape[:2]
    ch, cw = max(h // 2, 32), max(w // 2, 32)
    y, x = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
    out = img[y:y + ch, x:x + cw]
    out = cv2.resize(out, (2 * cw, 2 * ch), interpolation=cv2.INTER_CUBIC)
    if rng.random() < 0.5:
        out = out[:, ::-1]
    out = np.ascontiguousarray(np.rot90(out, int(rng.integers(0, 4))))
    grey = cv2.cvtColor(out, cv2.COLOR_BGR2GRAY)
    if float(np.std(out.astype(np.float32) - grey[..., None])) < 4.0:          # a grey photograph
        maps = (cv2.COLORMAP_JET, cv2.COLORMAP_VIRIDIS, cv2.COLORMAP_PLASMA, cv2.COLORMAP_TURBO,
                cv2.COLORMAP_OCEAN, cv2.COLORMAP_PINK)
        return cv2.applyColorMap(grey, maps[int(rng.integers(len(maps)))])
    hsv = cv2.cvtColor(out, cv2.COLOR_BGR2HSV)
    hsv[..., 0] = (hsv[..., 0].astype(np.int32) + int(rng.integers(30, 150))) % 180
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)


def _face_mosaic(rng, grid: int = 8) -> np.ndarray:
    """A grid of ``grid x grid`` faces of scikit-image's LFW subset (25 x 25 grey each),
    recoloured by a colour map: a poster of faces."""
    faces = np.load(texture_dir() / "lfw_subset.npy")                     # (200, 25, 25) in [0, 1]
    pick = rng.choice(len(faces), grid * grid, replace=False)
    tiles = (faces[pick] * 255).astype(np.uint8).reshape(grid, grid, 25, 25)
    mosaic = tiles.transpose(0, 2, 1, 3).reshape(grid * 25, grid * 25)
    mosaic = cv2.resize(mosaic, (16 * grid * 2, 16 * grid * 2), interpolation=cv2.INTER_CUBIC)
    maps = (cv2.COLORMAP_BONE, cv2.COLORMAP_AUTUMN, cv2.COLORMAP_WINTER, cv2.COLORMAP_SPRING)
    return cv2.applyColorMap(mosaic, maps[int(rng.integers(len(maps)))])


def _hall_textures(rng) -> list:
    tex = [_texture(n) for n in HALL_ORIGINALS]
    tex += [_face_mosaic(rng) for _ in range(4)]
    tex += [_variant(_texture(n), rng) for n in TEXTURES + TEXTURES[:8]]
    order = rng.permutation(len(tex))
    return [tex[i] for i in order]


def make_hall(length: float = 24.0, width: float = 12.0, height: float = 4.0, seed: int = 0) -> Room:
    """The ``hall`` scene: walls in panels of about 4 m (one texture each), a floor of
    4 x 4 m tiles, a ceiling, two rows of four pillars and four free-standing boards."""
    rng = np.random.default_rng([seed, 7])
    t = _hall_textures(rng)
    it = iter(range(10 ** 6))

    def tex():
        return t[next(it) % len(t)]

    L, W, H = length, width, height
    p = []
    # walls: (start corner, direction, length) walked counter-clockwise, normals inwards
    for o, u, n in (((0, 0), (1, 0), L), ((L, 0), (0, 1), W), ((L, W), (-1, 0), L), ((0, W), (0, -1), W)):
        k = max(1, int(round(n / 4.0)))
        step = n / k
        for j in range(k):
            a = np.array([o[0] + u[0] * j * step, o[1] + u[1] * j * step, 0.0])
            p.append(Plane(a, np.array([u[0] * step, u[1] * step, 0.0]), np.array([0, 0, H]), tex()))
    for x in np.arange(0, L, 4.0):
        for y in np.arange(0, W, 4.0):
            p.append(Plane(np.array([x, y, 0.0]), np.array([min(4.0, L - x), 0, 0.0]),
                           np.array([0, min(4.0, W - y), 0.0]), tex()))
    p.append(Plane(np.array([0, 0, H]), np.array([L, 0, 0.0]), np.array([0, W, 0.0]), tex()))
    for x in np.linspace(L / 5, 4 * L / 5, 4):
        for y in (W / 2 - 1.6, W / 2 + 1.6):
            p += _box((x, y, H / 2), (0.6, 0.6, H), [tex(), tex(), tex(), tex(), tex()])[:4]
    for x, y, yaw in ((3.0, 3.2, 0.3), (L - 3.0, W - 3.2, 0.3), (L / 2, 1.8, -0.2), (L / 2, W - 1.8, 0.2)):
        d = np.array([np.cos(yaw), np.sin(yaw), 0.0]) * 1.8
        o = np.array([x, y, 0.4]) - d / 2
        p.append(Plane(o, d, np.array([0, 0, 1.6]), tex()))                 # front
        p.append(Plane(o + d, -d, np.array([0, 0, 1.6]), tex()))            # back
    return Room(p, ((0.0, 0.0, 0.0), (L, W, H)))


def hall_trajectory(room: Room, n_frames: int, seed: int, fps: float = 10.0, phase: float | None = None):
    """Walk-through camera poses ``(n, 7)`` of the hall: a loop around the pillar rows
    (a rounded rectangle 3 m inside the walls, sway +-0.3 m) at about 1 m/s, height
    1.4-1.8 m, the camera turning over the whole yaw circle (one turn every 12-20 s on
    top of the walking direction, either sense), small pitch and roll.  ``phase`` in
    [0, 2 pi) is where on the loop the walk starts (random if None)."""
    rng = np.random.default_rng(seed)
    (x0, y0, _), (x1, y1, _) = room.bounds
    a, b = (x1 - x0) / 2 - 3.0, (y1 - y0) / 2 - 3.0
    c = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    tau = np.arange(n_frames) / fps
    perimeter = 2 * np.pi * np.sqrt((a * a + b * b) / 2)
    start = rng.uniform(0, 2 * np.pi) if phase is None else phase
    theta = start + 2 * np.pi * rng.uniform(0.85, 1.15) * tau / perimeter
    # superellipse (exponent 4): a rounded rectangle around the pillars
    ct, st = np.cos(theta), np.sin(theta)
    ex, ey = np.sign(ct) * np.abs(ct) ** 0.5, np.sign(st) * np.abs(st) ** 0.5
    sway = 0.3 * np.sin(2 * np.pi * rng.uniform(0.03, 0.08) * tau + rng.uniform(0, 6.3))
    pos = np.stack([c[0] + (a + sway) * ex, c[1] + (b + sway) * ey,
                    1.6 + 0.2 * np.sin(2 * np.pi * rng.uniform(0.03, 0.08) * tau + rng.uniform(0, 6.3))], axis=1)
    d = np.gradient(pos[:, :2], axis=0) if n_frames > 1 else np.array([[1.0, 0.0]])
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    spin = rng.choice([-1, 1]) * 2 * np.pi / rng.uniform(12, 20)
    yaw = heading + rng.uniform(0, 2 * np.pi) + spin * tau + np.radians(10) * np.sin(2 * np.pi * 0.3 * tau)
    pitch = np.radians(6) * np.sin(2 * np.pi * rng.uniform(0.1, 0.3) * tau + rng.uniform(0, 6.3))
    roll = np.radians(3) * np.sin(2 * np.pi * rng.uniform(0.1, 0.3) * tau + rng.uniform(0, 6.3))
    R = np.stack([camera_rotation(y, p, r) for y, p, r in zip(yaw, pitch, roll)])
    return np.concatenate([rotmat_to_quat(R), pos], axis=1)


def camera_rotation(yaw: float, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """Camera-to-world rotation (OpenCV camera axes) looking along ``yaw`` (about world z,
    radians), tilted up by ``pitch`` and rolled by ``roll`` about the optical axis."""
    f = np.array([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), np.sin(pitch)])
    r = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
    d = np.cross(f, r)
    r2 = r * np.cos(roll) + d * np.sin(roll)
    d2 = -r * np.sin(roll) + d * np.cos(roll)
    return np.stack([r2, d2, f], axis=1)


def project(points_w: np.ndarray, R_c2w: np.ndarray, C: np.ndarray, K: np.ndarray = DEFAULT_K):
    """Pinhole projection of world points ``(n, 3)``: pixels ``(n, 2)`` and depths ``(n,)``."""
    pc = (np.asarray(points_w, float) - C) @ R_c2w      # = R_w2c (P - C), row form
    uvw = pc @ K.T
    return uvw[:, :2] / uvw[:, 2:3], pc[:, 2]


@functools.lru_cache(maxsize=4)
def _pixel_grids(w: int, h: int):
    gy, gx = np.mgrid[0:h, 0:w].astype(np.float32)
    gy.flags.writeable = False
    gx.flags.writeable = False
    return gy, gx


def _clip_near(poly_c: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman clip of a camera-frame polygon against z >= NEAR."""
    out = []
    n = len(poly_c)
    for i in range(n):
        a, b = poly_c[i], poly_c[(i + 1) % n]
        ina, inb = a[2] >= NEAR, b[2] >= NEAR
        if ina:
            out.append(a)
        if ina != inb:
            s = (NEAR - a[2]) / (b[2] - a[2])
            out.append(a + s * (b - a))
    return np.array(out)


def render(room: Room, R_c2w: np.ndarray, C: np.ndarray, K: np.ndarray = DEFAULT_K,
           size=(WIDTH, HEIGHT), return_depth: bool = False, camera=None):
    """One BGR frame (uint8) of the room from camera pose (R_c2w, C).

    ``return_depth``: also return the z-buffer ``(h, w)`` float32, the analytic camera-z
    depth (metres, along the optical axis, as 7-Scenes' depth maps) of the surface drawn
    at each pixel; ``inf`` where nothing is drawn.  The colour image is the same either way.
    ``camera``: a ``sasse._core.camera.Camera`` or its string ``"MODEL W H PARAMS..."``;
    then K and size are the camera's (:func:`render_camera`), distortion included.
    """
    if camera is not None:
        return render_camera(room, R_c2w, C, camera, return_depth=return_depth)
    w, h = size
    img = np.zeros((h, w, 3), np.uint8)
    zbuf = np.full((h, w), np.inf, np.float32)
    R_w2c = R_c2w.T
    Kinv = np.linalg.inv(K)
    gy, gx = _pixel_grids(w, h)
    for pl in room.planes:
        corners_c = (pl.corners() - C) @ R_c2w
        poly = _clip_near(corners_c)
        if len(poly) < 3:
            continue
        pix = poly @ K.T
        pix = pix[:, :2] / pix[:, 2:3]
        x0, y0 = max(int(np.floor(pix[:, 0].min())), 0), max(int(np.floor(pix[:, 1].min())), 0)
        x1, y1 = min(int(np.ceil(pix[:, 0].max())) + 1, w), min(int(np.ceil(pix[:, 1].max())) + 1, h)
        if x0 >= x1 or y0 >= y1:
            continue
        bw, bh = x1 - x0, y1 - y0           # work in the polygon's bounding box only
        mask = np.zeros((bh, bw), np.uint8)
        cv2.fillConvexPoly(mask, np.round((pix - [x0, y0]) * 16).astype(np.int32), 1,
                           lineType=cv2.LINE_8, shift=4)
        # Depth of the plane along each pixel's ray: z = (n . p0) / (n . K^-1 [x y 1]).
        n_c = R_w2c @ np.cross(pl.U, pl.V)
        p0_c = R_w2c @ (pl.origin - C)
        nk = (n_c @ Kinv).astype(np.float32)
        denom = nk[0] * gx[y0:y1, x0:x1] + nk[1] * gy[y0:y1, x0:x1] + nk[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.float32(n_c @ p0_c) / denom
        zb = zbuf[y0:y1, x0:x1]
        closer = mask.view(bool) & (z < zb) & (z > 0)
        if not closer.any():
            continue
        # Texture row 0 is the top of the picture: it maps to origin + V ("up" edge).
        th, tw = pl.texture.shape[:2]
        shift = np.array([[1, 0, -x0], [0, 1, -y0], [0, 0, 1.0]])
        H = shift @ K @ R_w2c @ np.stack([pl.U / tw, -pl.V / th, pl.origin + pl.V - C], axis=1)
        warped = cv2.warpPerspective(pl.texture, H, (bw, bh), flags=cv2.INTER_LINEAR,
                                     borderMode=cv2.BORDER_REPLICATE)
        np.copyto(img[y0:y1, x0:x1], warped, where=closer[..., None])
        np.copyto(zb, z, where=closer)
    return (img, zbuf) if return_depth else img


@functools.lru_cache(maxsize=4)
def _distortion_maps(camera: str):
    """(K of the pinhole canvas, its size (w, h), map_x, map_y) that turn a pinhole
    render into the image of ``camera``: output pixel (u, v) samples the canvas at
    ``K_canvas [x, y, 1]``, (x, y) = ``Camera.normalized_of_pixels(u, v)``.  The canvas
    is the camera's pinhole part grown to hold every sampled pixel with a 2-pixel
    border (at most 4 times the image side); pixels that do not undistort (beyond the
    fold of a strong distortion) sample outside it, black."""
    from sasse import _core

    cam = _core.camera.Camera.parse(camera)
    w, h = int(cam.width), int(cam.height)
    gy, gx = np.mgrid[0:h, 0:w]
    n = np.asarray(cam.normalized_of_pixels(np.column_stack([gx.ravel(), gy.ravel()]).astype(float)))
    src = n * [cam.fx, cam.fy] + [cam.cx, cam.cy]
    ok = np.isfinite(src).all(1)
    if not ok.any():
        raise ValueError(f"camera {camera}: no pixel of the image undistorts")
    cap = 4 * max(w, h)
    lo = np.clip(np.floor(src[ok].min(0)) - 2, -cap, 0).astype(int)
    hi = np.clip(np.ceil(src[ok].max(0)) + 3, [w, h], [w + cap, h + cap]).astype(int)
    Kc = np.array(cam.K, float)
    Kc[0, 2] -= lo[0]
    Kc[1, 2] -= lo[1]
    src = np.where(ok[:, None], src - lo, -10.0)
    map_x = src[:, 0].reshape(h, w).astype(np.float32)
    map_y = src[:, 1].reshape(h, w).astype(np.float32)
    for a in (map_x, map_y):
        a.flags.writeable = False
    return Kc, (int(hi[0] - lo[0]), int(hi[1] - lo[1])), map_x, map_y


def render_camera(room: Room, R_c2w: np.ndarray, C: np.ndarray, camera, return_depth: bool = False):
    """One BGR frame (uint8) of the room through ``camera`` (a ``sasse._core.camera.Camera``
    or ``"MODEL W H PARAMS..."``; any model of the camera table).  Without distortion it
    is :func:`render` with the camera's K and size; with distortion, a pinhole render
    (the camera's pinhole part, on a canvas grown to cover the image) is remapped: each
    output pixel is undistorted (``Camera.normalized_of_pixels``) to the canvas pixel it
    shows, sampled bilinearly (depth: nearest, so no depth is blended across an edge).
    A point X then appears at ``Camera.project(X)``."""
    from sasse import _core

    cam = camera if isinstance(camera, _core.camera.Camera) else _core.camera.Camera.parse(str(camera))
    if not cam.has_distortion:
        return render(room, R_c2w, C, np.array(cam.K, float), (int(cam.width), int(cam.height)), return_depth)
    Kc, size, map_x, map_y = _distortion_maps(cam.to_string())
    out = render(room, R_c2w, C, Kc, size, return_depth)
    img, z = out if return_depth else (out, None)
    img = cv2.remap(img, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    if not return_depth:
        return img
    z = cv2.remap(z, map_x, map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=np.inf)
    return img, z


#: Depth PNG value of pixels without a surface (7-Scenes' "invalid" value).
DEPTH_INVALID = 65535


def depth_to_png(z: np.ndarray) -> np.ndarray:
    """uint16 millimetres of a depth map in metres (7-Scenes ``.depth.png``); no surface,
    or beyond 65.534 m, is :data:`DEPTH_INVALID`."""
    mm = np.round(np.asarray(z, np.float64) * 1000.0)
    ok = np.isfinite(mm) & (mm > 0) & (mm < DEPTH_INVALID)
    return np.where(ok, mm, DEPTH_INVALID).astype(np.uint16)


def trajectory(room: Room, n_frames: int, seed: int, fps: float = 30.0, phase: float | None = None):
    """Handheld-like camera poses ``(n, 7)``: a walk around the room's centre.

    Like the sequences of 7-Scenes, every sequence covers the same space: the camera
    moves along an ellipse about the centre (0.45 m/s on average; radii a third of
    the room) looking outwards at the walls, with per-sequence sway of the path (+-0.2 m),
    height (1.2-1.7 m), yaw sweeps (+-35 deg), pitch and roll.  ``phase`` (radians)
    is where on the ellipse the sequence starts (random if None).
    """
    rng = np.random.default_rng(seed)
    (x0, y0, _), (x1, y1, _) = room.bounds
    c = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    ax, ay = 0.33 * (x1 - x0), 0.33 * (y1 - y0)
    tau = np.arange(n_frames) / fps
    start = rng.uniform(0, 2 * np.pi) if phase is None else phase
    omega = 0.45 / np.hypot(ax, ay) * np.sqrt(2) * rng.uniform(0.85, 1.15)
    theta = start + omega * tau + 0.05 * np.sin(2 * np.pi * rng.uniform(0.1, 0.2) * tau)
    sway = 0.2 * np.sin(2 * np.pi * rng.uniform(0.05, 0.12) * tau + rng.uniform(0, 6.3))
    rad = 1.0 + sway / np.hypot(ax, ay)
    pos = np.stack([c[0] + ax * rad * np.cos(theta), c[1] + ay * rad * np.sin(theta),
                    1.45 + 0.25 * np.sin(2 * np.pi * rng.uniform(0.03, 0.08) * tau + rng.uniform(0, 6.3))], axis=1)
    yaw = theta + np.radians(35) * np.sin(2 * np.pi * rng.uniform(0.05, 0.12) * tau + rng.uniform(0, 6.3)) \
        + np.radians(8) * np.sin(2 * np.pi * rng.uniform(0.3, 0.5) * tau)
    pitch = np.radians(8) * np.sin(2 * np.pi * rng.uniform(0.1, 0.3) * tau + rng.uniform(0, 6.3)) - np.radians(5)
    roll = np.radians(3) * np.sin(2 * np.pi * rng.uniform(0.1, 0.3) * tau + rng.uniform(0, 6.3))
    R = np.stack([camera_rotation(y, p, r) for y, p, r in zip(yaw, pitch, roll)])
    return np.concatenate([rotmat_to_quat(R), pos], axis=1)


@dataclass(frozen=True)
class Scene:
    """A built-in scene: its builder ``make(seed) -> Room``, its trajectory
    ``trajectory(room, n, seed, phase=...)`` and how far apart the sequences start
    (a fraction of the loop: they revisit each other's ground)."""

    name: str
    make: object
    trajectory: object
    start_spread: float
    description: str


SCENES = {
    "room": Scene("room", make_room, trajectory, 0.4,
                  "6 x 5 x 3 m room, boxes and posters; handheld walk at 30 Hz looking outwards"),
    "hall": Scene("hall", make_hall, hall_trajectory, 2 * np.pi * 0.75,
                  "24 x 12 x 4 m hall, pillars and boards; walk-through at 10 Hz turning over the whole yaw circle"),
}


def scene_spec(name: str) -> Scene:
    """The :class:`Scene` of a built-in scene name (:data:`SCENES`)."""
    if name not in SCENES:
        raise ValueError(f"scene must be one of {tuple(SCENES)}, got {name!r}")
    return SCENES[name]


def _photometric(img: np.ndarray, rng) -> np.ndarray:
    """Exposure gain in [0.75, 1.25]; Gaussian sensor noise, one draw per pixel added to
    the three channels (sigma 2 grey levels: in the grey image the features see, as much
    noise as sigma 3 drawn per channel, at a third of the cost); then a Gaussian blur of
    sigma in [0.3, 1.2] for about three frames in four."""
    gain = rng.uniform(0.75, 1.25)
    noise = rng.standard_normal(img.shape[:2] + (1,), dtype=np.float32)
    out = img.astype(np.float32)
    out *= np.float32(gain)
    out += noise * np.float32(2.0)
    sigma = rng.uniform(0.0, 1.2)
    if sigma > 0.3:
        out = cv2.GaussianBlur(out, (0, 0), sigma)
    return np.clip(out, 0, 255, out=out).astype(np.uint8)


def _write_pose(path: Path, P: np.ndarray) -> None:
    T = np.eye(4)
    T[:3, :3] = quat_to_rotmat(P[:4])
    T[:3, 3] = P[4:]
    path.write_text("".join("\t".join(f"{v: .7e}" for v in row) + "\t\n" for row in T))


def relative_poses(P: np.ndarray, rng, sigma_t: float = 0.005, sigma_r_deg: float = 0.1) -> np.ndarray:
    """Noisy VO: row i (i >= 1) is frame i in frame i-1, ``[qw qx qy qz tx ty tz]`` with
    ``t = R_{i-1}^T (C_i - C_{i-1}) + noise``, so that ``C_i - C_{i-1} = R_{i-1} t``."""
    R = quat_to_rotmat(P[:, :4])
    out = np.full((len(P), 7), np.nan)
    for i in range(1, len(P)):
        Rrel = R[i - 1].T @ R[i]
        axis = rng.normal(size=3)
        ang = np.radians(sigma_r_deg) * rng.normal()
        k = axis / np.linalg.norm(axis)
        Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        Rn = np.eye(3) + np.sin(ang) * Kx + (1 - np.cos(ang)) * Kx @ Kx
        t = R[i - 1].T @ (P[i, 4:] - P[i - 1, 4:]) + rng.normal(0, sigma_t, 3)
        out[i] = np.r_[rotmat_to_quat(Rrel @ Rn), t]
    return out


@functools.lru_cache(maxsize=2)
def _cached_room(seed: int, scene: str = "room") -> Room:
    return scene_spec(scene).make(seed=seed)


def _frame_rng(seed: int, sequence: int, frame: int):
    """Photometric noise of one frame: its own stream (a spawned child of the sequence's
    seed), so any split of the frames over processes gives the same bytes."""
    return np.random.default_rng(np.random.SeedSequence([seed, sequence], spawn_key=(frame,)))


def _render_frames(seed: int, size, frames, scene: str = "room", depth: bool = False, camera=None) -> int:
    """Worker: render and write ``frames`` = [(png path, sequence, frame, pose 7)]; with
    ``depth`` also ``frame-XXXXXX.depth.png`` beside each colour image; ``camera``: a
    camera string (:func:`render_camera`), else the built-in K at ``size``."""
    room = _cached_room(seed, scene)
    for path, s, i, p in frames:
        img = render(room, quat_to_rotmat(p[:4]), p[4:], size=size, return_depth=depth, camera=camera)
        if depth:
            img, z = img
            dpath = path.replace(".color.png", ".depth.png")
            if not cv2.imwrite(dpath, depth_to_png(z)):
                raise OSError(f"{dpath}: cannot write the rendered depth")
        if not cv2.imwrite(path, _photometric(img, _frame_rng(seed, s, i))):
            raise OSError(f"{path}: cannot write the rendered frame")
    return len(frames)


def _worker_init():
    cv2.setNumThreads(1)        # processes are the parallelism


def sequence_trajectory(scene: str, room: Room, seed: int, sequence: int, n_sequences: int, frames: int):
    """Poses ``(frames, 7)`` of sequence ``sequence`` (1-based) of ``n_sequences`` that
    :func:`render_dataset` renders, and the sequence's random stream after drawing them
    (it goes on to the VO noise).  Starts are spread over part of the loop, so the
    sequences revisit each other's ground (as 7-Scenes' test sequences revisit the
    training ones)."""
    spec = scene_spec(scene)
    rng = np.random.default_rng([seed, sequence])
    start = float(np.random.default_rng(seed).uniform(0, 2 * np.pi)) \
        + spec.start_spread * (sequence - 1) / max(n_sequences - 1, 1)
    return spec.trajectory(room, frames, seed=int(rng.integers(2**31)), phase=start), rng


def render_dataset(out, n_sequences: int = 4, frames_per_sequence: int = 300, seed: int = 0,
                   test_sequences=None, size=None, n_jobs: int = 1, progress: bool = False,
                   chunk_size: int = 16, scene: str = "room", depth: bool = True, camera=None,
                   splits=("train", "test")) -> Path:
    """Render sequences of the built-in ``scene`` (:data:`SCENES`) into ``out`` in the
    7-Scenes layout; returns ``out``.

    Writes ``seq-XX/frame-XXXXXX.color.png`` and ``.pose.txt``, ``TrainSplit.txt`` and
    ``TestSplit.txt`` (CRLF, as the real files), and per sequence ``vo.txt`` with lines
    ``frame qw qx qy qz tx ty tz`` (relative pose of each frame in the previous one).
    ``test_sequences`` defaults to the last ``max(1, n_sequences // 4)`` sequences.
    Deterministic for a seed, and the files are byte-identical for any ``n_jobs``: at
    most that many processes render chunks of ``chunk_size`` frames, one process per
    :data:`MIN_FRAMES_PER_PROCESS` frames (a worker's start costs about a second).  ``progress`` draws a
    bar on stderr when it is a terminal (:class:`sasse.progress.ProgressBar`).
    ``depth`` (default True, as 7-Scenes has them) also writes ``frame-XXXXXX.depth.png``
    beside each colour image (uint16 millimetres of camera-z, :data:`DEPTH_INVALID` where
    no surface; registered to the colour camera, unlike 7-Scenes' own depth); False
    leaves them out, and the colour files are byte-identical either way.

    ``size``: (width, height), default 640 x 480, with the built-in K.  ``camera``: a
    ``sasse._core.camera.Camera`` or ``"MODEL W H PARAMS..."`` (COLMAP syntax, any model
    of the camera table) to render through instead (:func:`render_camera`); its size is
    the image size (a different ``size`` is refused), and :data:`CAMERA_FILE` holds it
    beside ``intrinsics.txt`` (its pinhole part), so the loader reads the whole camera.
    The poses and the photometric noise are those of the same call without a camera.
    ``splits``: the splits whose sequences are rendered (``("test",)``: the test
    trajectory only, with an empty ``TrainSplit.txt``); the others' are the same
    whatever is left out.
    """

    for name, v in (("n_sequences", n_sequences), ("frames_per_sequence", frames_per_sequence),
                    ("n_jobs", n_jobs), ("chunk_size", chunk_size)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
    scene_spec(scene)                     # an unknown scene fails before anything is written
    size, camera = _render_camera_args(size, camera)
    if isinstance(splits, str) or not set(splits) <= {"train", "test"} or not splits:
        raise ValueError(f"splits must be a non-empty subset of ('train', 'test'), got {splits!r}")
    out = Path(out)
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    try:
        _render_into(out, n_sequences, frames_per_sequence, seed, test_sequences, size, n_jobs, progress, chunk_size, scene, depth,
                     camera, tuple(splits))
    except BaseException:
        if created:                       # a folder this call made: no partial scene is left
            import shutil

            shutil.rmtree(out, ignore_errors=True)
        raise
    return out


#: The camera of a rendered scene, one line ``MODEL W H PARAMS...`` (COLMAP syntax),
#: written by :func:`render_dataset` with a ``camera`` and read by the 7-Scenes loader.
CAMERA_FILE = "camera.txt"


def _render_camera_args(size, camera):
    """(size, camera string or None) of render_dataset's arguments; ValueError naming
    the camera field, or a size that contradicts the camera's."""
    if camera is None:
        return (WIDTH, HEIGHT) if size is None else tuple(int(v) for v in size), None
    from sasse import _core

    if not isinstance(camera, _core.camera.Camera):
        if not isinstance(camera, str):
            raise TypeError(f"camera must be a Camera or a 'MODEL W H PARAMS...' string, got {type(camera).__name__}")
        try:
            camera = _core.camera.Camera.parse(camera)
        except _core.camera.CameraError as e:
            raise ValueError(f"camera: {e}") from None
    own = (int(camera.width), int(camera.height))
    if size is not None and tuple(int(v) for v in size) != own:
        raise ValueError(f"size {tuple(size)} contradicts the camera's {own[0]} x {own[1]}; give one of them")
    return own, camera.to_string()


def _render_into(out, n_sequences, frames_per_sequence, seed, test_sequences, size, n_jobs, progress, chunk_size, scene, depth,
                 camera=None, splits=("train", "test")):
    """The body of :func:`render_dataset` once ``out`` exists."""
    from sasse.progress import ProgressBar

    if test_sequences is None:
        test_sequences = list(range(n_sequences - max(1, n_sequences // 4) + 1, n_sequences + 1))
    train = [s for s in range(1, n_sequences + 1) if s not in test_sequences]
    train = train if "train" in splits else []
    test_sequences = list(test_sequences) if "test" in splits else []
    (out / "TrainSplit.txt").write_bytes("".join(f"sequence{s}\r\n" for s in train).encode())
    (out / "TestSplit.txt").write_bytes("".join(f"sequence{s}\r\n" for s in test_sequences).encode())
    K = DEFAULT_K   # the loader reads the camera from here (7-Scenes' own is cx = 320, cy = 240)
    if camera is not None:
        from sasse import _core

        cam = _core.camera.Camera.parse(camera)
        K = np.array(cam.K, float)
        (out / CAMERA_FILE).write_text(f"# MODEL WIDTH HEIGHT PARAMS... (COLMAP)\n{camera}\n")
    fmt = "g" if camera is None else ".17g"   # the built-in K as before; a camera's exactly
    (out / "intrinsics.txt").write_text("# fx fy cx cy width height\n" + " ".join(
        format(v, fmt) for v in (K[0, 0], K[1, 1], K[0, 2], K[1, 2])) + f" {size[0]} {size[1]}\n")
    room = _cached_room(seed, scene)
    frames = []
    for s in sorted(train + test_sequences):
        P, rng = sequence_trajectory(scene, room, seed, s, n_sequences, frames_per_sequence)
        d = out / f"seq-{s:02d}"
        d.mkdir(exist_ok=True)
        vo = relative_poses(P, rng)
        with open(d / "vo.txt", "w") as f:
            f.write("# frame qw qx qy qz tx ty tz: pose of frame i in frame i-1 (noisy VO)\n")
            for i in range(1, len(P)):
                f.write(f"{i} " + " ".join(f"{v:.9g}" for v in vo[i]) + "\n")
        for i in range(frames_per_sequence):
            _write_pose(d / f"frame-{i:06d}.pose.txt", P[i])
            frames.append((str(d / f"frame-{i:06d}.color.png"), s, i, P[i]))
    chunks = [frames[a:a + chunk_size] for a in range(0, len(frames), chunk_size)]
    size = tuple(int(v) for v in size)
    workers = min(n_jobs, len(chunks), max(1, len(frames) // MIN_FRAMES_PER_PROCESS))
    with ProgressBar(len(frames), desc="render", enabled=progress, unit="frame") as bar:
        if workers == 1:
            for c in chunks:
                bar.update(_render_frames(seed, size, c, scene, depth, camera))
        else:
            from sasse._pool import process_pool

            with process_pool(workers, _worker_init) as pool:
                futs = [pool.submit(_render_frames, seed, size, c, scene, depth, camera) for c in chunks]
                try:
                    for f in futs:
                        bar.update(f.result())
                except BaseException:
                    for f in futs:
                        f.cancel()
                    raise
