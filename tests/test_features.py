"""Local features, VLAD (numpy / C++), Fisher vectors, batch extraction and its cache.

Images are drawn with OpenCV (no network, no bundled photos).  References are written
here from the formulas, independently of sasse.features.
"""
import logging
import os
import pickle

import cv2
import numpy as np
import pytest
from sklearn.mixture import GaussianMixture

from sasse import _core
from sasse.features import (FisherVector, ImageDescriptor, ImageReadError, LocalFeatures, VLAD, extract,
                            load_descriptors, vlad_numpy)
from sasse.synthetic import crop, sift_like_locals, write_crops
from sasse.synthetic import textured_canvas as make_canvas


# ------------------------------------------------------------------ images
@pytest.fixture(scope="module")
def canvas():
    return make_canvas(0)


@pytest.fixture(scope="module")
def image_files(tmp_path_factory, canvas):
    return write_crops(tmp_path_factory.mktemp("imgs"), canvas)


# ------------------------------------------------------------- references
def vlad_reference(X, C, intra=True, power=True, l2=True):
    """VLAD from the formula, one descriptor and one codeword at a time."""
    K, D = C.shape
    V = np.zeros((K, D))
    for x in np.asarray(X, np.float64):
        dists = [np.sum((x - c) ** 2) for c in C.astype(np.float64)]
        k = int(np.argmin(dists))
        V[k] += x - C[k]
    if intra:
        for k in range(K):
            n = np.sqrt(np.sum(V[k] ** 2))
            if n > 0:
                V[k] /= n
    v = V.reshape(-1)
    if power:
        v = np.array([np.sign(t) * np.sqrt(abs(t)) for t in v])
    if l2 and np.linalg.norm(v) > 0:
        v = v / np.sqrt(np.sum(v ** 2))
    return v


OPTIONS = [(i, p, l) for i in (False, True) for p in (False, True) for l in (False, True)]


@pytest.fixture(scope="module")
def sift_like():
    return sift_like_locals(400, seed=3)


# ------------------------------------------------------------------- VLAD
@pytest.mark.parametrize("opts", OPTIONS)
def test_vlad_numpy_matches_the_formula(sift_like, opts):
    X, C = sift_like
    ref = vlad_reference(X[:120], C, *opts)
    got = vlad_numpy(X[:120], C, *opts)
    scale = max(1.0, np.abs(ref).max())
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-6 * scale)


@pytest.mark.parametrize("opts", OPTIONS)
def test_vlad_cpp_agrees_with_numpy(sift_like, opts):
    X, C = sift_like
    a = _core.vlad_aggregate(X, C, *opts)
    b = vlad_numpy(X, C, *opts)
    if opts[0] or opts[2]:
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-5)
    else:   # unnormalized sums of 400 residuals: relative agreement
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5 * np.abs(b).max())


@pytest.mark.parametrize("n,D,K", [(1, 128, 8), (7, 256, 3), (1000, 128, 8), (300, 5, 1), (600, 256, 16)])
def test_vlad_cpp_agrees_with_numpy_on_shapes(n, D, K):
    rng = np.random.default_rng(n + D + K)
    X = rng.random((n, D)).astype(np.float32)
    C = rng.random((K, D)).astype(np.float32)
    enc = _core.VladEncoder(C)
    np.testing.assert_allclose(enc.encode(X), vlad_numpy(X, C), rtol=0, atol=1e-5)
    assert enc.dim == K * D


@pytest.mark.parametrize("kernel", _core._vlad_kernels())
@pytest.mark.parametrize("K,D", [(8, 128), (3, 16), (11, 256), (1, 8)])
def test_vlad_kernels_agree_with_the_reference(kernel, K, D):
    rng = np.random.default_rng(K * D)
    C = rng.random((K, D)).astype(np.float32)
    X = rng.random((257, D)).astype(np.float32)
    want = vlad_numpy(X, C, False, False, False).reshape(K, D)
    got = _core._vlad_accumulate(kernel, X, C)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(got, _core._vlad_accumulate("scalar", X, C), rtol=1e-5, atol=1e-4)


def test_vlad_normalizations(sift_like):
    X, C = sift_like
    assert np.linalg.norm(_core.vlad_aggregate(X, C)) == pytest.approx(1.0, abs=1e-6)
    intra = _core.vlad_aggregate(X, C, True, False, False).reshape(8, 128)
    np.testing.assert_allclose(np.linalg.norm(intra, axis=1), 1.0, atol=1e-6)
    # power normalization is invertible: sign(v) v^2 recovers the un-powered vector
    raw = _core.vlad_aggregate(X, C, True, False, False)
    pw = _core.vlad_aggregate(X, C, True, True, False)
    np.testing.assert_allclose(np.sign(pw) * pw ** 2, raw, atol=1e-6)
    assert not np.allclose(pw, raw, atol=1e-3)


def test_vlad_no_keypoints_is_the_zero_vector(sift_like):
    _, C = sift_like
    empty = np.zeros((0, 128), np.float32)
    for opts in OPTIONS:
        assert not _core.vlad_aggregate(empty, C, *opts).any()
        assert not vlad_numpy(empty, C, *opts).any()


def test_vlad_ties_go_to_the_lowest_codeword():
    C = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]], np.float32)
    X = np.array([[2.0, 0.0]], np.float32)
    for v in (_core.vlad_aggregate(X, C, False, False, False), vlad_numpy(X, C, False, False, False),
              vlad_reference(X, C, False, False, False)):
        np.testing.assert_allclose(v, [1, 0, 0, 0, 0, 0])


def test_vlad_errors_state_expected_and_found(sift_like):
    X, C = sift_like
    with pytest.raises(ValueError, match=r"must have shape \(n, 128\), got \(400, 64\)"):
        _core.vlad_aggregate(np.ascontiguousarray(X[:, :64]), C)
    with pytest.raises(ValueError, match=r"must have shape \(n, 128\), got \(400, 64\)"):
        VLAD().set_codebook(C).encode(X[:, :64])
    with pytest.raises(ValueError, match="backend must be one of"):
        VLAD(backend="gpu").set_codebook(C).encode(X)
    with pytest.raises(ValueError, match="intra_norm must be a bool"):
        VLAD(intra_norm="yes").fit(X)


def test_vlad_estimator_fit_is_seeded_and_backends_agree(sift_like):
    X, _ = sift_like
    locs = [X[:150], X[150:300], X[300:]]
    a = VLAD(n_clusters=8, random_state=1).fit(locs)
    b = VLAD(n_clusters=8, random_state=1).fit(locs)
    np.testing.assert_array_equal(a.codebook_, b.codebook_)
    assert a.codebook_.dtype == np.float32 and a.dim == 1024
    Va = a.transform(locs)
    Vn = VLAD(backend="numpy").set_codebook(a.codebook_).transform(locs)
    np.testing.assert_allclose(Va, Vn, atol=1e-5)
    assert pickle.loads(pickle.dumps(a)).encode(X[:10]).shape == (1024,)


def test_vlad_section_round_trip_and_validation(sift_like):
    import struct

    import sasse

    X, C = sift_like
    v = VLAD(power_norm=False).set_codebook(C)
    body = v.to_section(1, 500, 8)                            # RootSIFT (D = 128)
    assert len(body) == 24 + 4 * 8 * 128
    # independent: the documented layout, read with struct / numpy
    assert struct.unpack_from("<6I", body) == (8, 128, 0b101, 1, 500, 8)
    np.testing.assert_array_equal(np.frombuffer(body, "<f4", offset=24).reshape(8, 128), C)
    w = _core.VladEncoder.from_section(body)                 # the one reader (C++ section table)
    assert (w.local, w.max_features, w.orb_levels, w.power_norm, w.intra_norm, w.l2_norm) == (1, 500, 8, False, True, True)
    np.testing.assert_array_equal(w.codebook, C)
    assert w.to_section() == body
    with pytest.raises(sasse.FormatError, match=r"'VLAD' section length: expected 24 \+ 4 K D = 4120 bytes, found 4116"):
        _core.VladEncoder.from_section(body[:-4])
    with pytest.raises(sasse.FormatError, match=r"byte 8: 'VLAD' section: options: expected a subset of the bits "
                                                r"0x00000007, found 0x00000009"):
        _core.VladEncoder.from_section(body[:8] + b"\x09\0\0\0" + body[12:])
    with pytest.raises(sasse.FormatError, match=r"byte 20: 'VLAD' section: orb_levels: expected 1 <= orb_levels <= 32"):
        _core.VladEncoder.from_section(body[:20] + b"\0\0\0\0" + body[24:])
    with pytest.raises(sasse.FormatError, match=r"byte 4: 'VLAD' section: D: expected 256 \(the length of local "
                                                r"feature orb\), found 128"):
        _core.VladEncoder.from_section(body[:12] + b"\2\0\0\0" + body[16:])


# ----------------------------------------------------------------- Fisher
def fisher_reference(X, w, mu, var, power=True, l2=True):
    """Fisher vector from the formula, posteriors from scikit-learn (independent)."""
    K, D = mu.shape
    gmm = GaussianMixture(K, covariance_type="diag")
    gmm.weights_, gmm.means_, gmm.covariances_ = w.astype(float), mu.astype(float), var.astype(float)
    gmm.precisions_cholesky_ = 1.0 / np.sqrt(var.astype(float))
    g = gmm.predict_proba(X.astype(float))
    n = len(X)
    sd = np.sqrt(var.astype(float))
    Gm, Gs = np.zeros((K, D)), np.zeros((K, D))
    for k in range(K):
        z = (X - mu[k]) / sd[k]
        Gm[k] = (g[:, k:k + 1] * z).sum(0) / (n * np.sqrt(w[k]))
        Gs[k] = (g[:, k:k + 1] * (z ** 2 - 1)).sum(0) / (n * np.sqrt(2 * w[k]))
    v = np.concatenate([Gm.ravel(), Gs.ravel()])
    if power:
        v = np.sign(v) * np.sqrt(np.abs(v))
    if l2:
        v /= np.linalg.norm(v)
    return v


@pytest.mark.parametrize("power,l2", [(True, True), (False, False), (True, False)])
def test_fisher_vector_matches_the_formula(sift_like, power, l2):
    X, _ = sift_like
    fv = FisherVector(n_components=4, power_norm=power, l2_norm=l2, random_state=0).fit(X[:300] / 50)
    q = X[300:] / 50
    v = fv.encode(q)
    assert v.shape == (2 * 4 * 128,) and fv.dim == 1024
    ref = fisher_reference(q, fv.weights_, fv.means_, fv.variances_, power, l2)
    np.testing.assert_allclose(v, ref, rtol=1e-4, atol=1e-5 * max(1, np.abs(ref).max()))
    if l2:
        assert np.linalg.norm(v) == pytest.approx(1.0, abs=1e-5)
    assert not fv.encode(np.zeros((0, 128))).any()


def test_fisher_section_round_trip(sift_like):
    import struct

    import sasse

    X, _ = sift_like
    fv = FisherVector(n_components=3, random_state=0).fit(X / 50)
    body = fv.to_section(1, 300)
    assert len(body) == 24 + 4 * 3 * (1 + 2 * 128)
    assert struct.unpack_from("<6I", body) == (3, 128, 0b11, 1, 300, 8)      # the documented layout
    a = np.frombuffer(body, "<f4", offset=24)
    np.testing.assert_array_equal(a[:3], fv.weights_)
    np.testing.assert_array_equal(a[3:3 + 384].reshape(3, 128), fv.means_)
    np.testing.assert_array_equal(a[3 + 384:].reshape(3, 128), fv.variances_)
    _core.validate_sections({"FISH": body})                  # the C++ reader accepts it
    with pytest.raises(sasse.FormatError, match=r"'FISH' section length: expected 24 \+ 4 K \(1 \+ 2 D\) = 3108 bytes, found 3112"):
        _core.validate_sections({"FISH": body + b"\0\0\0\0"})


# ---------------------------------------------------------- local features
def test_sift_rootsift_orb_shapes_and_cap(canvas):
    img = crop(canvas, 0, 0, 240, 320)
    s = LocalFeatures("sift", max_features=200).compute(img)
    assert s.dtype == np.float32 and s.shape[1] == 128 and 50 < len(s) <= 200
    r = LocalFeatures("rootsift", max_features=200).compute(img)
    assert r.shape == s.shape
    np.testing.assert_allclose(np.linalg.norm(r, axis=1), 1.0, atol=1e-5)   # sqrt of L1-normalized
    np.testing.assert_allclose(r, np.sqrt(s / s.sum(1, keepdims=True)), atol=1e-6)
    o = LocalFeatures("orb", max_features=150).compute(img)
    assert o.shape[1] == 256 and 20 < len(o) <= 150 and set(np.unique(o)) <= {0.0, 1.0}
    _, raw = cv2.ORB_create(nfeatures=150).detectAndCompute(img, None)
    np.testing.assert_array_equal(np.packbits(o.astype(np.uint8), axis=1), raw)


def test_color_and_gray_inputs_agree(canvas):
    gray = crop(canvas, 40, 40)
    f = LocalFeatures("sift", 300)
    ref = f.compute(gray)
    np.testing.assert_array_equal(f.compute(np.dstack([gray] * 3)), ref)
    np.testing.assert_array_equal(f.compute(np.dstack([gray] * 3 + [np.full_like(gray, 255)])), ref)
    np.testing.assert_array_equal(f.compute(gray[:, :, None]), ref)
    np.testing.assert_array_equal(f.compute(gray.astype(np.float64) / 255.0), ref)
    with pytest.raises(ValueError, match=r"image must have shape \(H, W\), \(H, W, 3\) or \(H, W, 4\), got \(4, 4, 2\)"):
        f.compute(np.zeros((4, 4, 2), np.uint8))
    with pytest.raises(ValueError, match="kind must be one of"):
        LocalFeatures("surf")
    with pytest.raises(ValueError, match="orb_levels applies to orb only"):
        LocalFeatures("sift", orb_levels=4)


def test_image_without_keypoints_gives_zeros(sift_like):
    flat = np.full((120, 160), 77, np.uint8)
    for kind, D in (("sift", 128), ("orb", 256)):
        assert LocalFeatures(kind).compute(flat).shape == (0, D)
    _, C = sift_like
    desc = ImageDescriptor(LocalFeatures("sift"), VLAD().set_codebook(C))
    v = desc.compute(flat)
    assert v.shape == (1024,) and not v.any()


def test_corrupt_missing_and_empty_files_name_the_file(tmp_path, image_files):
    bad = tmp_path / "corrupt.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n" + os.urandom(64))
    empty = tmp_path / "empty.jpg"
    empty.write_bytes(b"")
    f = LocalFeatures("orb", 100)
    for p, why in ((bad, "corrupt"), (empty, "empty file"), (tmp_path / "missing.png", "No such file")):
        with pytest.raises(ImageReadError, match=why) as e:
            f.compute(p)
        assert str(p) in str(e.value) and e.value.path == str(p)
    with pytest.raises(ImageReadError, match="corrupt.png"):
        extract([image_files[0], str(bad)], f, progress=False)


def test_on_error_skip_reports(tmp_path, image_files, caplog):
    bad = tmp_path / "corrupt.png"
    bad.write_bytes(b"garbage")
    f = LocalFeatures("orb", 100)
    with caplog.at_level(logging.WARNING, logger="sasse.features"):
        res = extract([image_files[0], str(bad), image_files[1]], f, progress=False, on_error="skip")
    assert list(res.indices) == [0, 2] and len(res.descriptors) == 2
    assert res.skipped[0][:2] == (1, str(bad)) and "decodable" in res.skipped[0][2]
    assert "corrupt.png" in caplog.text
    with pytest.raises(ValueError, match="on_error must be one of"):
        extract([], f, on_error="ignore")


# ------------------------------------------------------ batch and the cache
def test_cache_hits_misses_and_invalidation(tmp_path, image_files):
    cache = tmp_path / "cache"
    files = image_files[:4]
    f = LocalFeatures("orb", 120)
    first = extract(files, f, cache_dir=cache, progress=False)
    assert (first.cache_hits, first.cache_misses) == (0, 4) and len(list(cache.glob("*.npz"))) == 4
    for path, d in zip(files, first.descriptors):
        np.testing.assert_array_equal(d, f.compute(path))
        assert d.dtype == np.float32 and d.shape[1] == 256
    with np.load(next(cache.glob("*.npz"))) as z:       # ORB cached packed
        assert z["desc"].dtype == np.uint8 and z["desc"].shape[1] == 32
    again = extract(files, f, cache_dir=cache, progress=False)
    assert (again.cache_hits, again.cache_misses) == (4, 0)
    for a, b in zip(first.descriptors, again.descriptors):
        np.testing.assert_array_equal(a, b)
    # a changed parameter misses every image
    other = extract(files, LocalFeatures("orb", 60), cache_dir=cache, progress=False)
    assert (other.cache_hits, other.cache_misses) == (0, 4)
    assert all(len(d) <= 60 for d in other.descriptors)
    # a touched file (new mtime) misses only that file
    st = os.stat(files[2])
    os.utime(files[2], ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    touched = extract(files, f, cache_dir=cache, progress=False)
    assert (touched.cache_hits, touched.cache_misses) == (3, 1)
    # a damaged cache entry is a miss, not an error
    for p in cache.glob("*.npz"):
        p.write_bytes(b"junk")
    assert extract(files, f, cache_dir=cache, progress=False).cache_misses == 4


def test_global_descriptor_cache_key_includes_the_codebook(tmp_path, image_files, sift_like):
    _, C = sift_like
    cache = tmp_path / "c"
    d1 = ImageDescriptor(LocalFeatures("sift", 100), VLAD().set_codebook(C))
    d2 = ImageDescriptor(LocalFeatures("sift", 100), VLAD().set_codebook(C + 1))
    assert extract(image_files[:2], d1, cache_dir=cache, progress=False).cache_misses == 2
    assert extract(image_files[:2], d2, cache_dir=cache, progress=False).cache_misses == 2
    assert extract(image_files[:2], d1, cache_dir=cache, progress=False).cache_hits == 2


@pytest.mark.slow
def test_process_parallel_equals_serial(image_files, capsys, monkeypatch):
    import io
    import sys

    class Terminal(io.StringIO):                 # the bar is drawn on a terminal only
        def isatty(self):
            return True

    f = LocalFeatures("sift", 150)
    serial = extract(image_files, f, progress=False)
    with monkeypatch.context() as m:
        m.setattr(sys, "stderr", Terminal())
        par = extract(image_files, f, n_jobs=2, chunk_size=3, progress=True)
        assert "12/12" in sys.stderr.getvalue()
    assert capsys.readouterr().err == ""
    assert len(par.descriptors) == len(serial.descriptors) == 12
    for a, b in zip(serial.descriptors, par.descriptors):
        np.testing.assert_array_equal(a, b)
    orb = LocalFeatures("orb", 200)           # packed in the workers, unpacked here
    for a, b in zip(extract(image_files, orb, progress=False).descriptors,
                    extract(image_files, orb, n_jobs=2, chunk_size=4, progress=False).descriptors):
        np.testing.assert_array_equal(a, b)
    capsys.readouterr()
    extract(image_files[:2], f, progress=False)
    assert capsys.readouterr().err == ""


def test_user_descriptors_load(tmp_path):
    X = np.random.default_rng(0).random((5, 16))
    np.save(tmp_path / "X.npy", X)
    np.testing.assert_array_equal(load_descriptors(tmp_path / "X.npy", 16), X.astype(np.float32))
    with pytest.raises(ValueError, match=r"must have shape \(n, 32\), got \(5, 16\)"):
        load_descriptors(X, 32)
    with pytest.raises(ValueError, match="cannot read descriptors"):
        load_descriptors(tmp_path / "nope.npy")
