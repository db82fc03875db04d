"""`sasse update` extends the landmark map: a model trained with --keep-stats on two
sequences of the rendered hall keeps its landmark pool (LMPL); an update with a third
sequence merges that sequence's pool into it and selects the map again within its bytes.

References: the landmarks' projections into the new frames (known poses, the camera,
visibility by the rendered depth), `Localizer.localize` of the new frames' images
against their known poses, and a pool built here from every frame's keypoints (a
back-projection and a voxel grouping written from the documented rules with numpy
and dicts, nothing of sasse.landmarks); the C++ reader's refusals of damaged LMPL
bodies.  One scene (3 sequences of 8 frames, 320 x 240) and one training serve all."""
import os
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from sasse import _core, model_io
from sasse.cli import main

CAMERA = "PINHOLE 320 240 262.5 262.5 159.5 119.5"
FX, FY, CX, CY, W, H = 262.5, 262.5, 159.5, 119.5, 320, 240
VOXEL = 0.02


def _split(root, seqs, src, name="scene", frames=None, depth=True, intrinsics=None):
    """A 7-Scenes folder ``root/name`` whose training split is the sequences ``seqs`` of ``src``."""
    out = Path(root) / name
    out.mkdir(parents=True)
    for s in seqs:
        shutil.copytree(src / f"seq-0{s}", out / f"seq-0{s}")
        for f in sorted((out / f"seq-0{s}").glob("frame-*.color.png"))[frames or 10**9:]:
            for g in (out / f"seq-0{s}").glob(f.name.replace(".color.png", ".*")):
                g.unlink()
        if not depth:
            for f in (out / f"seq-0{s}").glob("*.depth.png"):
                f.unlink()
    if intrinsics is None:
        shutil.copy(src / "intrinsics.txt", out)
        shutil.copy(src / "camera.txt", out)
    else:
        (out / "intrinsics.txt").write_text("# fx fy cx cy width height\n" + intrinsics + "\n")
    (out / "TrainSplit.txt").write_text("".join(f"sequence{s}\r\n" for s in seqs))
    (out / "TestSplit.txt").write_text("")
    return out


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """scikit-learn's k-means (the PQ codebooks, the VLAD codebook) in one OpenMP thread:
    its threads contend on a busy machine (train_pq of 2,000 landmarks, PQ 16 x 6: 19.8 s
    against 2.4 s in one thread at load 7); the results are not what is compared here."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        yield


@pytest.fixture(scope="module")
def hall(tmp_path_factory):
    from sasse.datasets.render import render_dataset

    root = tmp_path_factory.mktemp("mapupdate")
    full = render_dataset(root / "full", n_sequences=3, frames_per_sequence=8, seed=2, depth=True, scene="hall",
                          camera=CAMERA)
    old = _split(root / "a", [1, 2], full)
    new = _split(root / "b", [3], full)
    m = root / "m.sasse"
    assert main(["train", str(old), "-o", str(m), "--scheduler", "none", "--keep-stats", "--r", "8", "--clusters",
                 "1", "--rotation", "quaternion", "--landmarks", "depth", "-q"]) == 0
    u = root / "u.sasse"
    assert main(["update", str(m), str(new), "-o", str(u), "-q"]) == 0
    return {"root": root, "full": full, "old": old, "new": new, "m": m, "u": u}


def _rotation(q):
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _frames(ds):
    from sasse.datasets import load_dataset

    tr = load_dataset(ds).split("train")
    depth = [cv2.imread(str(p).replace(".color.png", ".depth.png"), cv2.IMREAD_UNCHANGED) for p in tr.image_paths]
    return tr, depth


def _visible(X, pose, depth):
    """How many world points X (n, 3) the camera of ``pose`` sees: in front, inside the
    image, and within 5 % of the rendered depth there (not occluded)."""
    R, c = _rotation(pose[:4]), np.asarray(pose[4:], float)
    Xc = (X - c) @ R
    z = Xc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = FX * Xc[:, 0] / z + CX, FY * Xc[:, 1] / z + CY
    ok = (z > 0) & (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
    d = np.zeros(len(X))
    d[ok] = depth[np.round(v[ok]).astype(int), np.round(u[ok]).astype(int)] / 1000.0
    return int((ok & (d > 0) & (np.abs(d - z) <= 0.05 * z)).sum())


def test_the_update_covers_and_localizes_the_new_sequence_within_the_budget(hall, tmp_path, capsys):
    from sasse import load
    from sasse.evaluation import pose_errors
    from sasse.scale.incremental import pool_from_model

    old, new = load(hall["m"]), load(hall["u"])
    assert len(old.landmarks) == len(new.landmarks) == 2000
    tr, depth = _frames(hall["new"])
    cover = {k: [_visible(m.landmarks.positions, p, z) for p, z in zip(tr.poses, depth)]
             for k, m in (("old", old), ("new", new))}
    # every new frame sees >= min_per_frame (20) landmarks of the updated map, far more than of the old one's
    assert min(cover["new"]) >= 20 and sum(cover["new"]) >= 5 * sum(cover["old"]), cover
    # the pool's own frame lists say the same of the landmarks it holds
    pool, settings = pool_from_model(model_io.load(hall["u"]))
    assert settings["n_frames"] == 24 and settings["min_per_frame"] == 20
    assert all(any(16 + i in f for f in pool[2]) for i in range(8))
    share = {}
    for k, m in (("old", old), ("new", new)):
        P = np.array([r.pose for r in m.localize(list(tr.image_paths))])
        te, re_ = pose_errors(P, tr.poses)
        share[k] = float(np.mean((te < 0.05) & (re_ < 5.0)))
    assert share["new"] >= 0.9 and share["new"] - share["old"] >= 0.5, share
    # within the budget on disk: the map's sections take the bytes they took, within the
    # pool's recorded map budget; the deployable file (strip) differs only by META
    info_m, info_u = model_io.describe(hall["m"]), model_io.describe(hall["u"])
    for tag in ("CAMK", "LMPQ", "LMKS"):
        assert info_m["extra_sections"][tag] == info_u["extra_sections"][tag]
    map_u = model_io.sections_bytes(new.landmarks.sections())
    assert map_u <= settings["map_bytes"]
    assert main(["strip", str(hall["u"]), "-o", str(tmp_path / "su.sasse")]) == 0
    assert main(["strip", str(hall["m"]), "-o", str(tmp_path / "sm.sasse")]) == 0
    assert "landmark pool removed" in capsys.readouterr().out
    su, sm = os.path.getsize(tmp_path / "su.sasse"), os.path.getsize(tmp_path / "sm.sasse")
    assert su == info_u["model_file_bytes"] and sm == info_m["model_file_bytes"]

    def meta_bytes(path):
        entries = _core.list_sections(Path(path).read_bytes())          # (tag, flags, offset, length)
        return next(16 + e[3] + (-e[3]) % 8 for e in entries if e[0] == "META")

    assert su - sm == meta_bytes(tmp_path / "su.sasse") - meta_bytes(tmp_path / "sm.sasse") <= 24
    assert not {"STAT", "LMPL"} & set(model_io.describe(tmp_path / "su.sasse")["extra_sections"])
    assert main(["info", str(hall["u"])]) == 0
    out = capsys.readouterr().out
    assert re.search(r"landmark pool \(LMPL\) [\d,]+ bytes", out) and "without the sections kept for updates" in out


# ------------------------------------------------------------------ the pool, from scratch
def _observations(tr, depth, frame0=0):
    """(positions, descriptors, frames) of every keypoint with depth: the documented rule
    (the 3 x 3 depths around the rounded keypoint valid and within 5 % of its own),
    back-projected through the pinhole camera and the pose."""
    from sasse.landmarks.build import rootsift

    Kinv = np.linalg.inv(np.array([[FX, 0, CX], [0, FY, CY], [0, 0, 1.0]]))
    P, D, F = [], [], []
    for i, (path, pose, d) in enumerate(zip(tr.image_paths, tr.poses, depth)):
        kp, desc = rootsift(path, 1000)
        z = d.astype(np.float32) / 1000.0
        z[(d == 0) | (d == 65535)] = np.nan
        for (x, y), dsc in zip(kp, desc):
            u = int(np.clip(np.round(x), 1, W - 2))
            v = int(np.clip(np.round(y), 1, H - 2))
            win, zc = z[v - 1:v + 2, u - 1:u + 2], z[v, u]
            if not (np.isfinite(win).all() and zc > 0 and win.max() - win.min() <= 0.05 * zc):
                continue
            ray = Kinv @ np.array([x, y, 1.0])
            P.append(_rotation(pose[:4]) @ (ray * zc) + np.asarray(pose[4:], float))
            D.append(dsc)
            F.append(frame0 + i)
    return np.array(P), np.array(D, np.float32), np.array(F)


def _reference_pool(batches):
    """{cell key: (mean position, frames, count, descriptor)} of observation batches
    deduplicated per 2 cm voxel all at once; the descriptor is the batch-wise rule of an
    update: the medoid of the first batch seen in the cell, replaced by a later batch's
    medoid when that batch holds more of the cell's observations than all before it."""
    cells = {}
    for b, (P, D, F) in enumerate(batches):
        for p, d, f in zip(P, D, F):
            cells.setdefault(tuple(np.floor(p / VOXEL).astype(np.int64)), []).append((b, p, d, f))
    out = {}
    for key, obs in cells.items():
        pos = np.mean([o[1] for o in obs], axis=0)
        desc, seen = None, 0
        for b in sorted({o[0] for o in obs}):
            ds = np.array([o[2] for o in obs if o[0] == b])
            if len(ds) > seen:
                desc = ds[np.argmin(((ds - ds.mean(0)) ** 2).sum(1))]
            seen += len(ds)
        out[key] = (pos, sorted({int(o[3]) for o in obs}), len(obs), desc)
    return out


def test_the_pool_after_updates_is_the_pool_of_every_frame_built_at_once(hall, tmp_path):
    """Depth observations do not depend on the other frames, so the updated pool is the
    pool of old + new frames deduplicated at once: the same cells (keys), positions to
    1e-9 m, frame lists and observation counts exactly; the descriptor of a cell seen by
    one side is that side's medoid, of a cell seen by both the medoid of the side with
    more observations (float16 as stored).  A second update (the new sequence again,
    frames 24-31) from the stored merged pool holds the same on all three batches."""
    from sasse.scale.incremental import pool_from_model, update

    told, dold = _frames(hall["old"])
    tnew, dnew = _frames(hall["new"])
    A, B = _observations(told, dold), _observations(tnew, dnew, 16)
    u2 = tmp_path / "u2.sasse"
    update(hall["u"], hall["new"], u2)
    B2 = (B[0], B[1], B[2] + 8)
    for path, batches in ((hall["m"], [A]), (hall["u"], [A, B]), (u2, [A, B, B2])):
        (P, D, F, raw, C), settings = pool_from_model(model_io.load(path))
        ref = _reference_pool(batches)
        keys = sorted(ref)
        assert settings["n_frames"] == 16 + 8 * (len(batches) - 1)
        assert raw == sum(len(b[0]) for b in batches)
        assert len(P) == len(ref)
        np.testing.assert_array_equal(np.floor(P / VOXEL).astype(np.int64), np.array(keys))
        np.testing.assert_allclose(P, np.array([ref[k][0] for k in keys]), rtol=0, atol=1e-9)
        assert [f.tolist() for f in F] == [ref[k][1] for k in keys]
        np.testing.assert_array_equal(C, [ref[k][2] for k in keys])
        np.testing.assert_array_equal(D.astype(np.float16), np.array([ref[k][3] for k in keys], np.float16))


# ------------------------------------------------------------------ refusals
def test_every_refusal_is_one_line_and_leaves_the_model_as_it_was(hall, capsys):
    root = hall["root"]
    nopool = root / "nopool.sasse"
    nopool.write_bytes(_core.without_sections(hall["m"].read_bytes(), ["LMPL"]))
    other_camera = _split(root / "c", [3], hall["full"], intrinsics="250 250 159.5 119.5 320 240")
    no_source = _split(root / "d", [3], hall["full"], frames=1, depth=False)
    cases = [
        (nopool, hall["new"], r"the model's landmark map \(2,000 landmarks\) has no landmark pool \(LMPL section\) "
                              r"to extend: .* train it again with --keep-stats"),
        (hall["m"], Path(f"{hall['m']}.store"), r"a descriptor store holds global descriptors only, no local "
                                                r"features, so the model's landmark map \(2,000 landmarks\) cannot"),
        (hall["m"], other_camera, r"frames of the camera 'PINHOLE 320 240 250 250 159.5 119.5', the model's landmark "
                                  r"map \(2,000 landmarks\) has the camera 'PINHOLE 320 240 262.5 262.5 159.5 "
                                  r"119.5' and a map has one camera"),
        (hall["m"], no_source, r"no landmark source for the new frames \(no depth images and no points3D, and one "
                               r"training image cannot be triangulated\)"),
    ]
    shutil.rmtree(f"{hall['m']}.update.store", ignore_errors=True)       # the fixture's update made it
    for model, frames, pattern in cases:
        before = model.read_bytes()
        out = root / "refused.sasse"
        capsys.readouterr()
        assert main(["update", str(model), str(frames), "-o", str(out), "-q"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("sasse update: error: ") and "Traceback" not in err, err
        assert re.search(pattern + r".*or pass --force to add the frames to the pose model and keep the map as it "
                                   r"is$", err.strip()), err
        assert model.read_bytes() == before and not out.exists() and not Path(f"{model}.update.store").exists()
    # in place too: the model file is not touched
    before = nopool.read_bytes()
    assert main(["update", str(nopool), str(hall["new"]), "-q"]) == 2
    assert nopool.read_bytes() == before
    # --force: the pose model takes the frames, the map is kept as it was
    from sasse import load

    assert main(["update", str(nopool), str(hall["new"]), "-o", str(root / "forced.sasse"), "--force", "-q"]) == 0
    kept, forced = load(hall["m"]).landmarks, load(root / "forced.sasse").landmarks
    np.testing.assert_array_equal(kept.codes, forced.codes)
    np.testing.assert_array_equal(kept.positions16, forced.positions16)
    assert "LMPL" not in model_io.describe(root / "forced.sasse")["extra_sections"]


def test_the_reader_refuses_a_damaged_pool(hall):
    """LMPL through the C++ reader (validate_sections, the load's rules): each damage is a
    FormatError naming the field; an LMPL without its map is refused too."""
    from sasse.scale.incremental import pool_from_model, pool_section

    m = model_io.load(hall["m"])
    secs = {t if isinstance(t, str) else t.decode(): bytes(b) for t, b in m.extra_sections.items()}
    _core.validate_sections(secs)
    pool, settings = pool_from_model(m)
    P, D, F, raw, C = pool

    def body(pool=pool, **over):
        return pool_section(pool, {**settings, **over})[1]

    F_late = [f.copy() for f in F]
    F_late[3] = np.array([settings["n_frames"]])
    F_order = [f.copy() for f in F]
    F_order[5] = np.array([4, 2])
    P_nan = P.copy()
    P_nan[7, 1] = np.nan
    cases = [
        (body((P, D, F_late, raw, C)), r"frame 0 of landmark 3: expected a frame < n_frames = 16, found 16"),
        (body((P, D, F_order, raw, C)), r"frame 1 of landmark 5: expected frames in increasing order, after 4"),
        (body((P_nan, D, F, raw, C)), r"position 7: expected finite metres"),
        (body((P, D, F, raw, np.where(np.arange(len(C)) == 2, 0, C))), r"count of landmark 2: expected >= 1"),
        (body((P, D[:, :64], F, raw, C)), r"dim: expected the map's m dsub = 128, found 64"),
        (body(pq_bits=4), r"pq_m, pq_bits: expected the map's 16, 2\^bits = 64, found 16, 4"),
        (body(voxel=-1.0), r"voxel: expected a positive number of metres"),
        (body(source="lidar"), r"source: expected depth, sfm or triangulate, found lidar"),
    ]
    for bad, pattern in cases:
        with pytest.raises(_core.FormatError, match=r"'LMPL' section: .*" + pattern):
            _core.validate_sections({**secs, "LMPL": bad})
    with pytest.raises(_core.FormatError, match=r"'LMPL' section: expected the landmark map it was selected for"):
        _core.validate_sections({"LMPL": secs["LMPL"]})


# ------------------------------------------------------------------ hostile inputs to update
def _with_pool(data: bytes, body: bytes) -> bytes:
    """The model file ``data`` with its LMPL body replaced (LMPL is the last section the
    writer emits), the section length, payload size and both CRCs made consistent, so
    the bytes reach the section parsers."""
    import struct
    import zlib

    at, length = next((e[2], e[3]) for e in _core.list_sections(data) if e[0] == "LMPL")
    assert at + 16 + length + (-length % 8) == len(data)
    b = bytearray(data[:at]) + b"LMPL" + struct.pack("<IQ", 0, len(body)) + body + b"\0" * (-len(body) % 8)
    struct.pack_into("<QI", b, 32, len(b) - 64, zlib.crc32(bytes(b[64:])))
    struct.pack_into("<I", b, 60, zlib.crc32(bytes(b[:60])))
    return bytes(b)


def _refused(args, model, out, pattern, capsys):
    before = model.read_bytes()
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("sasse update: error: ") and "Traceback" not in err, err
    assert re.search(pattern, err.strip()), err
    assert model.read_bytes() == before and (out is None or not out.exists())


def test_images_of_another_size_than_the_camera_are_refused(hall, capsys):
    """A dataset whose camera file says the map's camera (320 x 240) while its images are
    640 x 480: the keypoints would be back-projected through the wrong camera and the
    map take landmarks that are nowhere (was: accepted, 8 of 8 frames "covered").
    Refused naming the first image and both sizes; --force keeps the map."""
    from sasse import load

    root = hall["root"]
    big = _split(root / "big", [3], hall["full"], frames=2)
    for f in sorted(big.glob("seq-03/*.png")):
        im = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
        cv2.imwrite(str(f), cv2.resize(im, (2 * W, 2 * H), interpolation=cv2.INTER_NEAREST))
    out = root / "big.sasse"
    _refused(["update", str(hall["m"]), str(big), "-o", str(out), "-q"], hall["m"], out,
             r"seq-03/frame-000000\.color\.png: the image is 640 x 480 pixels \(2 of the 2 new images\), the dataset's "
             r"camera, the map's 'PINHOLE 320 240 262\.5 262\.5 159\.5 119\.5', is 320 x 240; .*or pass --force",
             capsys)
    assert main(["update", str(hall["m"]), str(big), "-o", str(out), "--force", "-q"]) == 0
    kept, forced = load(hall["m"]).landmarks, load(out).landmarks
    np.testing.assert_array_equal(kept.codes, forced.codes)
    np.testing.assert_array_equal(kept.positions16, forced.positions16)


def test_a_path_that_is_neither_a_folder_nor_a_store_is_named(hall, capsys):
    """A dataset path that does not exist or is a file (was: 'nope/manifest.json: no
    descriptor store here (manifest.json missing)', about a store the user never named)."""
    root = hall["root"]
    _refused(["update", str(hall["m"]), str(root / "nope"), "-q"], hall["m"], None,
             re.escape(f"{root / 'nope'}: No such file or directory") + "$", capsys)
    _refused(["update", str(hall["m"]), str(hall["u"]), "-q"], hall["m"], None,
             re.escape(f"{hall['u']}: Not a directory: expected a dataset folder or a descriptor store") + "$", capsys)


def test_a_pool_of_more_frames_than_the_statistics_is_refused(hall, tmp_path, capsys):
    """LMPL's n_frames is bounded by u32 only in the reader; the pool numbers training
    frames, so it cannot exceed STAT's count.  n_frames = 2^32 - 1 made the update
    allocate per-frame arrays of 32 GiB (was: 'internal error (MemoryError ...) This is
    a bug'); refused before extraction, naming the section and both counts."""
    from sasse.scale.incremental import pool_from_model, pool_section

    pool, settings = pool_from_model(model_io.load(hall["m"]))
    bad = tmp_path / "frames.sasse"
    bad.write_bytes(_with_pool(hall["m"].read_bytes(), pool_section(pool, {**settings, "n_frames": 2**32 - 1})[1]))
    model_io.load(bad)                              # a valid file for the reader
    out = tmp_path / "o.sasse"
    _refused(["update", str(bad), str(hall["new"]), "-o", str(out), "-q"], bad, out,
             r"frames\.sasse: byte \d+: 'LMPL' section: n_frames: expected at most the 16 training frames of the STAT "
             r"section, found 4,294,967,295; the landmark pool is damaged", capsys)


@pytest.mark.xfail(strict=True, reason="the model keeps no identity of its frames (STAT has counts, LMPL frame numbers): "
                                       "the same frames added again are merged a second time, the pose statistics "
                                       "and the pool's observations counted twice; refusing them needs the frames' "
                                       "keys in the file (a format change)")
def test_the_same_frames_added_twice_are_refused(hall, tmp_path, capsys):
    """hall['u'] already holds the new sequence (the fixture's update): adding it again
    should be refused in one line, not double its weight (it is: exit 0, 32 frames)."""
    out = tmp_path / "twice.sasse"
    _refused(["update", str(hall["u"]), str(hall["new"]), "-o", str(out), "-q"], hall["u"], out,
             r"already", capsys)
