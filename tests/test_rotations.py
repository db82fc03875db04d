"""The rotation table (``sasse/encoding.hpp``, ``kRotations``; ``sasse._core.rotations()``):
quaternion, hemisphere and matrix targets for every encoding.  The SO(3) projection is
checked against scipy on random noisy matrices (reflections included), the C++ decode
and confidence against the numpy mirror for every (encoding x rotation) row, and the
model file's rotation byte (format 1.2) for round trips, old files and bad bytes."""
import struct
import zlib

import numpy as np
import pytest
import scipy.linalg
from scipy.spatial.transform import Rotation

import sasse
from sasse import _core, codec, model_io
from sasse import _reference as reference
from sasse._reference import model as reference_model
from sasse.baselines import ROTATIONS as PEER_ROTATIONS
from sasse.estimator import SASSE
from sasse.pose import canonicalize, quat_to_rotmat, rotation_error_deg
from sasse.stats import PoseSummary
from sasse.synthetic import make_scene

ENCODINGS = [row["name"] for row in _core.encodings()]
ROTATIONS = ["quaternion", "hemisphere", "matrix"]
FIT_BITS = {"ieee": 16, "gray": 8, "continuous": 0, "thermometer": 16}
#: Pose components per representation, written out independently of the table.
COMPONENTS = {"quaternion": 7, "hemisphere": 7, "matrix": 12}


def _scipy_nearest_rotation(M):
    """Nearest rotation by Kabsch (scipy's align_vectors): the R maximizing
    tr(R^T M) maps the basis vectors e_i onto the columns of M."""
    return Rotation.align_vectors(M.T, np.eye(3))[0].as_matrix()


def _noisy_matrices(rng, n):
    R = Rotation.random(n, random_state=rng).as_matrix()
    out = [R + rng.normal(0, s, R.shape) for s in (1e-3, 0.1, 0.5)]
    out.append(-R + rng.normal(0, 0.05, R.shape))              # reflections: det < 0
    out.append(rng.standard_normal((n, 3, 3)))                  # arbitrary matrices
    return np.concatenate(out)


# ---------------------------------------------------------------- the table
def test_table_rows_in_code_order_and_shared_by_python_and_the_peer():
    rows = _core.rotations()
    assert [r["name"] for r in rows] == ROTATIONS
    assert [r["code"] for r in rows] == [0, 1, 2]
    assert codec.ROTATIONS == tuple(ROTATIONS) and PEER_ROTATIONS is codec.ROTATIONS
    assert codec.ROTATION_CODES == {"quaternion": 0, "hemisphere": 1, "matrix": 2}
    for r in ROTATIONS:
        assert codec.n_components(r) == COMPONENTS[r]
        assert codec.label_dim("ieee", 16, r) == 16 * COMPONENTS[r]
        assert codec.label_dim("continuous", 0, r) == COMPONENTS[r]


@pytest.mark.parametrize("bad", ["quat", "", None, 2])
def test_unknown_rotation_name_is_refused_everywhere(bad):
    with pytest.raises(ValueError, match=r"rotation must be one of \('quaternion', 'hemisphere', 'matrix'\)"):
        codec.check_rotation(bad)
    X = np.zeros((30, 4))
    P = np.tile([1.0, 0, 0, 0, 0, 0, 0], (30, 1))
    with pytest.raises(ValueError, match="rotation must be one of"):
        SASSE(rotation=bad).fit(X, P)
    if isinstance(bad, str):
        part = _core.Part(np.zeros((4, 1), np.float32), np.zeros(1, np.float32), np.zeros((1, 112), np.float32),
                          np.zeros(112, np.float32), -np.ones(7), np.ones(7), np.r_[1.0, 0, 0, 0, 0, 0, 0])
        with pytest.raises(ValueError, match=r"rotation must be 'quaternion', 'hemisphere' or 'matrix', got"):
            _core.Model("ieee", 16, 4, "float32", np.zeros((0, 5), np.float32), [part], rotation=bad)


# ---------------------------------------------------------------- projection onto SO(3)
def test_projection_matches_scipy_on_random_noisy_matrices_and_reflections():
    rng = np.random.default_rng(0)
    M = _noisy_matrices(rng, 200)
    got = _core.nearest_rotation(M)
    want = np.stack([_scipy_nearest_rotation(m) for m in M])
    np.testing.assert_allclose(got, want, atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(got), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.einsum("nji,njk->nik", got, got), np.broadcast_to(np.eye(3), got.shape),
                               atol=1e-12)
    # where det M > 0 the nearest rotation is the polar factor
    pos = np.linalg.det(M) > 0
    assert pos.sum() > 100 and (~pos).sum() > 100
    polar = np.stack([scipy.linalg.polar(m)[0] for m in M[pos]])
    np.testing.assert_allclose(got[pos], polar, atol=1e-9)
    # the numpy mirror is the same projection
    np.testing.assert_allclose(sasse.pose.nearest_rotation(M), want, atol=1e-9)


def test_matrix_decode_to_quaternion_matches_scipy_and_the_mirror():
    rng = np.random.default_rng(1)
    M = _noisy_matrices(rng, 100).reshape(-1, 9)
    fallback = np.eye(3).reshape(9)
    got = _core.decode_rotation("matrix", M, fallback)
    xyzw = np.stack([Rotation.from_matrix(_scipy_nearest_rotation(m.reshape(3, 3))).as_quat() for m in M])
    want = canonicalize(xyzw[:, [3, 0, 1, 2]])
    np.testing.assert_allclose(got, want, atol=1e-9)
    assert (got[:, 0] >= 0).all()
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-14)
    np.testing.assert_allclose(reference_model.rotation_to_quaternion("matrix", M, fallback), got, atol=1e-12)
    # degenerate (norm below 1e-6) values decode to the fallback's rotation
    R0 = Rotation.from_euler("z", 30, degrees=True)
    q0 = _core.decode_rotation("matrix", np.zeros((1, 9)), R0.as_matrix().reshape(9))[0]
    assert rotation_error_deg(q0[None], canonicalize(R0.as_quat()[[3, 0, 1, 2]])[None])[0] < 1e-6


@pytest.mark.parametrize("rotation", ["quaternion", "hemisphere"])
def test_quaternion_decode_renormalizes_and_canonicalizes(rotation):
    rng = np.random.default_rng(2)
    q = rng.standard_normal((500, 4))
    got = _core.decode_rotation(rotation, q, np.r_[1.0, 0, 0, 0])
    np.testing.assert_allclose(got, canonicalize(q / np.linalg.norm(q, axis=1, keepdims=True)), atol=1e-15)
    np.testing.assert_array_equal(_core.decode_rotation(rotation, np.zeros((1, 4)), np.r_[0.0, 1, 0, 0]),
                                  [[0.0, 1, 0, 0]])


# ---------------------------------------------------------------- targets
def test_hemisphere_and_matrix_targets():
    rng = np.random.default_rng(3)
    P = np.concatenate([canonicalize(Rotation.random(300, random_state=rng).as_quat()[:, [3, 0, 1, 2]]),
                        rng.normal(size=(300, 3))], axis=1)
    s = PoseSummary.from_poses(P, "hemisphere")
    ref = s.reference()
    comps = s.components(P)
    assert (comps[:, :4] @ ref >= 0).all()
    # the same rotation as the pose, up to sign
    np.testing.assert_allclose(np.abs(np.sum(comps[:, :4] * P[:, :4], axis=1)), 1.0, atol=1e-12)
    np.testing.assert_array_equal(s.lo, comps.min(0))
    m = PoseSummary.from_poses(P, "matrix")
    Mc = m.components(P)
    assert Mc.shape == (300, 12)
    xyzw = np.concatenate([P[:, 1:4], P[:, :1]], axis=1)
    np.testing.assert_allclose(Mc[:, :9].reshape(-1, 3, 3), Rotation.from_quat(xyzw).as_matrix(), atol=1e-12)
    assert (m.lo[:9] >= -1).all() and (m.hi[:9] <= 1).all()
    centre = m.center()
    np.testing.assert_allclose(centre[:9].reshape(3, 3), quat_to_rotmat(m.reference()), atol=1e-15)
    with pytest.raises(ValueError, match="hemisphere.* do not merge"):
        PoseSummary.from_poses(P[:100], "hemisphere").merge(PoseSummary.from_poses(P[100:], "hemisphere"))


# ---------------------------------------------------------------- fitted models
@pytest.fixture(scope="module")
def small():
    return make_scene(600, 200, d=64, seed=1)


@pytest.fixture(scope="module")
def fitted(small):
    cache = {}

    def get(enc, rot, k):
        if (enc, rot, k) not in cache:
            kw = dict(encoding=enc, n_clusters=k, random_state=0, rotation=rot)
            if enc != "continuous":
                kw.update(precision=FIT_BITS[enc], r=20)
            cache[enc, rot, k] = SASSE(**kw).fit(small.X_train, small.poses_train)
        return cache[enc, rot, k]

    return get


@pytest.mark.parametrize("enc", ENCODINGS)
@pytest.mark.parametrize("rot", ROTATIONS)
@pytest.mark.parametrize("k", [1, 3])
def test_core_decode_and_confidence_equal_numpy_for_every_row(fitted, small, enc, rot, k):
    est = fitted(enc, rot, k)
    C = COMPONENTS[rot]
    assert est.label_dim_ == C * max(FIT_BITS[enc], 1)
    X = np.ascontiguousarray(small.X_test, np.float32)
    core = est.core_model("float32")
    assert (core.rotation, core.num_components, core.label_dim) == (rot, C, est.label_dim_)
    parts, S = core.decision_batch(X)
    arrays = est.export_arrays("float32")
    assert arrays["rotation"] == rot and all(p["lo"].shape == (C,) for p in arrays["parts"])
    got = np.array([core.decode_scores(s, int(j)) for s, j in zip(S, parts)])
    want = np.concatenate([reference.safe_decode(arrays, arrays["parts"][j], S[i][None].astype(np.float64))
                           for i, j in enumerate(parts)])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
    # confidence of the same score rows (the core's float32 scores, so that no bit
    # near a zero score can differ), router margins of the mirror
    margin = reference_model.router_margin(arrays, X)
    conf = np.array([core.confidence(s, int(j), float(m)) for s, j, m in zip(S, parts, margin)])
    conf_ref = np.concatenate([reference_model.confidence(arrays, arrays["parts"][j], S[i][None].astype(np.float64),
                                                          margin[i:i + 1]) for i, j in enumerate(parts)])
    np.testing.assert_allclose(conf, conf_ref, rtol=1e-9, atol=1e-15)
    assert ((conf > 0) & (conf <= 1)).all() and np.unique(conf).size > 10
    # far-off inputs: confidence stays in (0, 1], poses unit and finite
    rng = np.random.default_rng(0)
    far = np.ascontiguousarray(rng.standard_normal((20, X.shape[1])) * 3e37, np.float32)
    Pf, cf = core.predict_batch_with_confidence(far)
    assert np.isfinite(Pf).all() and ((cf > 0) & (cf <= 1)).all()
    np.testing.assert_allclose(np.linalg.norm(Pf[:, :4], axis=1), 1.0, atol=1e-12)


@pytest.mark.parametrize("enc", ENCODINGS)
def test_matrix_storage_counts_twelve_components(fitted, enc):
    est = fitted(enc, "matrix", 3)
    st = model_io.storage(est)
    L = 12 * max(FIT_BITS[enc], 1)
    r = est.r_
    assert st["bounds"] == 3 * 3 * 12 * 8
    assert st["Z"] == int(sum(r)) * L * 2
    assert st["biases"] == int(sum(r + L)) * 4


@pytest.mark.parametrize("rot", ROTATIONS)
@pytest.mark.parametrize("enc", ["thermometer", "continuous"])
def test_round_trip_records_the_rotation_and_predicts_identically(fitted, small, tmp_path, rot, enc):
    est = fitted(enc, rot, 3)
    path = est.save(tmp_path / "m.sasse")
    data = path.read_bytes()
    assert struct.unpack_from("<HH", data, 4) == (1, 2)
    assert data[44] == codec.ROTATION_CODES[rot]
    m = sasse.Model.load(path)
    assert m.rotation == rot
    X = np.ascontiguousarray(small.X_test, np.float32)
    np.testing.assert_array_equal(m.predict_batch(X), est.predict(X))
    info = model_io.describe(path)
    assert info["rotation"] == rot
    assert all(p["bounds"] == 3 * COMPONENTS[rot] * 8 for p in info["per_part"])
    assert info["storage_bytes"]["bounds"] == sum(p["bounds"] for p in info["per_part"])


def test_info_shows_the_rotation(fitted, tmp_path, capsys):
    from sasse.cli import main

    path = fitted("ieee", "matrix", 1).save(tmp_path / "m.sasse")
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "decoder sign, rotation matrix, L = 192" in out
    d, r = 64, int(fitted("ieee", "matrix", 1).r_[0])
    assert f"paper formula 8(k r (d+12b) + (k-1)(d+1)) = {8 * r * (d + 192):,} bytes at float64" in out


def _with_header_byte(data, offset, value):
    data = bytearray(data)
    data[offset] = value
    struct.pack_into("<I", data, 60, zlib.crc32(bytes(data[:60])))
    return bytes(data)


@pytest.mark.parametrize("bad", [3, 255])
def test_unknown_rotation_byte_is_a_format_error_at_offset_44(fitted, bad):
    data = model_io.encode_model(fitted("ieee", "quaternion", 1).export_arrays("float32"))
    with pytest.raises(sasse.FormatError, match=rf"byte 44: rotation: expected 0, 1 or 2, found {bad}$") as e:
        _core.Model.from_bytes(_with_header_byte(data, 44, bad))
    assert e.value.offset == 44


def test_a_quaternion_file_relabelled_matrix_is_refused_by_its_part_lengths(fitted):
    data = model_io.encode_model(fitted("ieee", "quaternion", 1).export_arrays("float32"))
    with pytest.raises(sasse.FormatError, match=r"part label dim: expected 192, found 112"):
        _core.Model.from_bytes(_with_header_byte(data, 44, 2))


def test_matrix_centre_must_be_a_rotation():
    L = 12 * 16
    bad_centre = np.r_[np.ones(9), 0, 0, 0]
    part = _core.Part(np.zeros((4, 1), np.float32), np.zeros(1, np.float32), np.zeros((1, L), np.float32),
                      np.zeros(L, np.float32), -np.ones(12), np.ones(12), bad_centre)
    with pytest.raises(ValueError, match=r"part 0: center rotation matrix must be a rotation"):
        _core.Model("ieee", 16, 4, "float32", np.zeros((0, 5), np.float32), [part], rotation="matrix")
    part = _core.Part(np.zeros((4, 1), np.float32), np.zeros(1, np.float32), np.zeros((1, L), np.float32),
                      np.zeros(L, np.float32), -2 * np.ones(12), np.ones(12), np.r_[np.eye(3).ravel(), 0, 0, 0])
    with pytest.raises(ValueError, match=r"rotation bounds lo\[0:9\], hi\[0:9\] must lie in \[-1, 1\]"):
        _core.Model("ieee", 16, 4, "float32", np.zeros((0, 5), np.float32), [part], rotation="matrix")
    with pytest.raises(ValueError, match=r"part 0: lo must have 12 entries, got 7"):
        _core.Model("ieee", 16, 4, "float32", np.zeros((0, 5), np.float32),
                    [_core.Part(np.zeros((4, 1), np.float32), np.zeros(1, np.float32), np.zeros((1, L), np.float32),
                                np.zeros(L, np.float32), -np.ones(7), np.ones(7), np.r_[1.0, 0, 0, 0, 0, 0, 0])],
                    rotation="matrix")


def test_quaternion_default_is_the_format_1_1_file_apart_from_the_version(fitted):
    """The paper's configuration writes byte 44 = 0 (reserved zero before 1.2): a 1.1
    file of the same model differs only in the version field and the header CRC."""
    arrays = fitted("ieee", "quaternion", 3).export_arrays("float16")
    new = model_io.encode_model(arrays)
    old = model_io.encode_model(arrays, version=(1, 1))
    assert new[44] == 0 and new[8:60] == old[8:60] and new[64:] == old[64:]
    a, b = _core.Model.from_bytes(new), _core.Model.from_bytes(old)
    X = np.random.default_rng(0).standard_normal((50, 64)).astype(np.float32)
    np.testing.assert_array_equal(a.predict_batch(X), b.predict_batch(X))
    assert b.rotation == "quaternion"


def test_every_representation_fits_the_scene(fitted, small):
    """Every representation fits the synthetic scene to a useful accuracy (a broken
    target or decode would give errors near those of a random rotation, ~126 deg)."""
    for rot in ROTATIONS:
        est = fitted("continuous", rot, 1)
        P = est.predict(small.X_test)
        assert np.median(rotation_error_deg(P[:, :4], small.poses_test[:, :4])) < 60


def test_scale_fit_honours_the_rotation(small, tmp_path):
    from sasse.scale.fit import fit_store
    from sasse.scale.store import DescriptorStore

    st = DescriptorStore.create(tmp_path / "store", small.X_train.shape[1])
    st.append(small.X_train, small.poses_train)
    est = SASSE(encoding="thermometer", precision=16, r=20, n_clusters=1, rotation="matrix", random_state=0)
    fit_store(st, estimator=est)
    ref = SASSE(encoding="thermometer", precision=16, r=20, n_clusters=1, rotation="matrix",
                random_state=0).fit(small.X_train, small.poses_train)
    assert est.label_dim_ == 12 * 16
    np.testing.assert_allclose(est.predict(small.X_test), ref.predict(small.X_test), atol=1e-6)


@pytest.mark.slow
def test_cli_train_rotation_end_to_end_and_update_refuses_it(tmp_path, capsys):
    """`sasse train --rotation` through the in-memory and the store path; `sasse info`
    shows it; an incremental update of a hemisphere model is a one-line error."""
    from argparse import Namespace

    from sasse.cli import main, train_config
    from sasse.datasets.render import render_dataset

    none = dict(encoding=None, precision=None, r=None, clusters=None, decoder=None)
    assert train_config(Namespace(paper=True, rotation="matrix", **none))[1]["rotation"] == "matrix"
    assert "rotation" not in train_config(Namespace(paper=True, rotation=None, **none))[1]
    mode, (_, space, _) = train_config(Namespace(paper=False, rotation="matrix", budget="100KB", **none))
    assert mode == "select" and space.rotations == ("matrix",)
    scene = tmp_path / "scene"
    render_dataset(scene, n_sequences=2, frames_per_sequence=30, seed=2, depth=False)
    m = tmp_path / "m.sasse"
    assert main(["train", "--landmarks", "none", str(scene), "-o", str(m), "--descriptor", "vlad-orb", "--clusters", "1",
                 "--rotation", "matrix", "-q"]) == 0
    # explicit options fix the configuration, the rest (b included) from RECOMMENDED
    assert sasse.Model.load(m).rotation == "matrix" and sasse.Model.load(m).label_dim == 12 * sasse.RECOMMENDED["precision"]
    capsys.readouterr()
    assert main(["info", str(m)]) == 0
    assert f"rotation matrix, L = {12 * sasse.RECOMMENDED['precision']}" in capsys.readouterr().out
    h = tmp_path / "h.sasse"
    assert main(["train", "--landmarks", "none", str(scene), "-o", str(h), "--descriptor", "vlad-orb", "--clusters", "1",
                 "--rotation", "hemisphere", "--scheduler", "none", "--keep-stats", "-q"]) == 0
    assert sasse.Model.load(h).rotation == "hemisphere"
    capsys.readouterr()
    assert main(["update", str(h), str(scene), "-o", str(tmp_path / "u.sasse"), "-q"]) == 2
    err = capsys.readouterr().err
    assert "incremental update supports rotation='quaternion' only" in err and err.count("\n") == 1
    with pytest.raises(SystemExit) as e:
        main(["train", str(scene), "-o", str(tmp_path / "x.sasse"), "--rotation", "euler"])
    assert e.value.code == 2
    assert "invalid choice: 'euler'" in capsys.readouterr().err
