"""Small valid model files, one per kind of section, from tiny synthetic data (about
one second in all), and the golden 1.0 file: the bases the campaign mutates."""
from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

#: base name -> the section types its mutations aim at
TARGETS = {
    "plain": (b"HEAD", b"ROUT", b"PART", b"META"),
    "golden": (b"HEAD", b"PART"),          # tests/data/golden_v1.sasse, format 1.0
    "matrix": (b"HEAD", b"PART"),
    "vlad": (b"VLAD", b"HEAD"),
    "fisher": (b"FISH",),
    "locf": (b"LOCF", b"VLAD"),
    "landmarks": (b"CAMK", b"LMPQ", b"LMKS"),
    "stat": (b"STAT",),
    "lknd": (b"LKND", b"VLAD", b"LMKS"),   # user feature rows named by VLAD and LMKS
    "lmpl": (b"LMPL",),                    # the landmark pool beside STAT and its map (last: the others keep their seeds)
}

#: The LKND rows of the "lknd" base: (code, dim, flags, name); the VLAD names 256, the
#: landmark map 258.
USER_ROWS = ((256, 8, 0, b"desc8"), (257, 256, 1, b"bits-x"), (258, 128, 0, b"my_feat"))


def lknd_body(rows) -> bytes:
    """An LKND body as docs/model-format.md lays it out: u32 version 1, u32 count, then
    per row u32 code, dim, flags, name length and the name zero-padded to 4."""
    out = struct.pack("<II", 1, len(rows))
    for code, dim, flags, name in rows:
        out += struct.pack("<IIII", code, dim, flags, len(name)) + name + b"\0" * (-len(name) % 4)
    return out


#: The selection settings of the "lmpl" base's pool (a map of m = 8, ks = 16).
LMPL_SETTINGS = {"n_frames": 10, "source": "depth", "n_landmarks": 40, "pq_m": 8, "pq_bits": 4, "min_per_frame": 20,
                 "max_features": 800, "seed": 0, "voxel": 0.02, "map_bytes": 1500}


def lmpl_pool(rng, n=29, dim=128, n_frames=10):
    """A landmark pool with counts (positions, descriptors, frames, observations, counts)
    of ``n`` landmarks, each seen by 1 to 3 of ``n_frames`` frames; an odd n and an odd
    number of frames leave padding after the counts and after the last array."""
    F = [np.sort(rng.choice(n_frames, int(rng.integers(1, 4)), replace=False)) for _ in range(n)]
    if sum(map(len, F)) % 2 == 0:
        F[0] = F[0][:-1] if len(F[0]) > 1 else np.arange(2)
    C = rng.integers(1, 5, n)
    return rng.normal(size=(n, 3)), rng.random((n, dim)).astype(np.float32), F, int(C.sum()) + 3, C


def _fit(d, **kw):
    from sasse import SASSE
    from sasse.synthetic import make_scene

    sc = make_scene(240, 10, d=d, seed=1)
    return SASSE(random_state=0, **kw).fit(sc.X_train, sc.poses_train)


def build(folder: Path) -> dict:
    """``{name: bytes}`` of every base, written in ``folder``."""
    from sasse import Localizer, model_io
    from sasse.features.descriptor import ImageDescriptor
    from sasse.features.fisher import FisherVector
    from sasse.features.local import LocalFeatures
    from sasse.features.vlad import VLAD
    from sasse.landmarks import LandmarkMapData
    from sasse.scale.fit import fit_store
    from sasse.scale.incremental import save_with_stats
    from sasse.scale.store import DescriptorStore
    from sasse.synthetic import make_scene
    from sasse import SASSE

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    model_io.save(_fit(32, r=4, n_clusters=2, encoding="gray", precision=4), folder / "plain.sasse")
    model_io.save(_fit(24, r=3, encoding="continuous", rotation="matrix", dtype="float32"), folder / "matrix.sasse")
    vlad = ImageDescriptor(LocalFeatures("rootsift", 500),
                           VLAD(n_clusters=2).set_codebook(rng.random((2, 128)).astype(np.float32)))
    ev = _fit(256, r=4, n_clusters=2, encoding="ieee", precision=16, decoder="range")
    Localizer(ev, vlad).save(folder / "vlad.sasse")
    fv = FisherVector(n_components=1).set_gmm(np.ones(1), rng.random((1, 128)), rng.random((1, 128)) + 0.5)
    Localizer(_fit(256, r=4, encoding="thermometer", precision=3), ImageDescriptor(LocalFeatures("sift", 300), fv)
              ).save(folder / "fisher.sasse")
    # The fast preset's local features (ORB, 1000 features, 8 levels, downscale 4), K = 1.
    orb = VLAD(n_clusters=1).set_codebook((rng.random((1, 256)) > 0.5).astype(np.float32))
    Localizer(_fit(256, r=4, rotation="hemisphere"), ImageDescriptor(LocalFeatures("orb", 1000, 8, downscale=4), orb)
              ).save(folder / "locf.sasse")
    n, m, ks, dsub = 40, 8, 16, 16
    lm = LandmarkMapData.from_arrays(rng.normal(size=(n, 3)), rng.integers(0, ks, (n, m)),
                                     rng.random((m, ks, dsub)).astype(np.float16),
                                     {"fx": 500.0, "fy": 510.0, "cx": 320.0, "cy": 240.0, "width": 640, "height": 480},
                                     max_features=800)
    loc = Localizer(ev, vlad)
    loc.set_landmarks(lm)
    loc.save(folder / "landmarks.sasse")
    sc = make_scene(300, 10, d=16, seed=2)
    st = DescriptorStore.create(folder / "store", 16)
    st.append(sc.X_train, sc.poses_train)
    est = fit_store(st, SASSE(r=3, n_clusters=2, encoding="gray", precision=3, random_state=0), keep_stats=True)
    save_with_stats(Localizer(est, None), folder / "stat.sasse")
    # What `sasse train --keep-stats` with a map writes: STAT, the map and the pool it
    # was selected from (LMPL; dim = the map's m dsub = 128, pq_bits = log2 ks).
    loc = Localizer(est, None)
    loc.set_landmarks(lm)
    save_with_stats(loc, folder / "lmpl.sasse", pool={"pool": lmpl_pool(np.random.default_rng(5)),
                                                      "settings": LMPL_SETTINGS})
    # User feature rows: a VLAD of user kind 256 (D = 8, K = 2, d = 16) and a landmark
    # map of user kind 258 (a version-2 LMKS, m dsub = 128).
    vb = struct.pack("<IIIIII", 2, 8, 7, 256, 500, 8) + rng.random((2, 8)).astype("<f4").tobytes()
    secs = {t: b for t, b, _ in lm.sections()}
    lmks = bytearray(secs[b"LMKS"])
    struct.pack_into("<I", lmks, 12, 258)
    model_io.save(_fit(16, r=4), folder / "lknd.sasse", descriptor="vlad",
                  extra_sections=[(b"LKND", lknd_body(USER_ROWS), 0), (b"VLAD", vb, 0), (b"CAMK", secs[b"CAMK"], 0),
                                  (b"LMPQ", secs[b"LMPQ"], 0), (b"LMKS", bytes(lmks), 0)])
    golden = Path(__file__).parents[1] / "data" / "golden_v1.sasse"
    (folder / "golden.sasse").write_bytes(golden.read_bytes())
    return {name: (folder / f"{name}.sasse").read_bytes() for name in TARGETS}
