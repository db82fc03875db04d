"""Writer of the .sasse model file (the reader is C++: ``sasse._core.Model.load``).

Layout (docs/model-format.md): a 64-byte little-endian header with the dimensions
and two CRC-32 checksums, then sections ``tag u32-flags u64-length body`` padded to 8
bytes: ``ROUT`` (router, k > 1), one ``PART`` per part, ``META`` (JSON), and any
optional sections of the descriptor (later issues).

A save never writes a file that would not load or that predicts differently from the
model in memory (:func:`save`, docs/bad-input.md):

1. the weights rounded to the storage dtype must be finite (an overflow names the
   array and suggests float32);
2. the encoded bytes are read back by the C++ reader (:meth:`sasse._core.Model.from_bytes`);
3. that model's poses on the estimator's check sample (``SASSE.check_X_``: up to 128
   training descriptors kept by ``fit``) must agree with the in-memory float32 model:
   the 90th percentile of the position change at most ``SAVE_TOL_POSITION`` of the
   training position extent (the diagonal of the bounding box of the training
   positions), and of the rotation change at most ``SAVE_TOL_DEG`` degrees.  Normal
   float16 rounding changes no pose at that percentile on the synthetic scenes
   (measured 0 m / 0 deg); descriptors scaled by 1e8 change it by 2.06 m / 59.5 deg
   (docs/architecture.md, "Bad input: nothing lost, nothing misleading").

Only then are the bytes written, to a temporary file beside the target (see
:func:`_atomic_write` for the symlink, hard-link and temp-file policy).
"""
from __future__ import annotations

import contextlib
import json
import os
import secrets
import signal
import stat
import struct
import threading
import time
import zlib
from pathlib import Path

import numpy as np

from sasse import _core
from sasse.codec import DECODERS, ENCODING_CODES, ROTATION_CODES, label_dim, n_components

__all__ = ["MAGIC", "FORMAT_VERSION", "HEADER_BYTES", "DESCRIPTOR_KINDS", "RESERVED_TAGS", "ModelSaveError",
           "encode_model", "save", "load", "describe", "storage", "paper_storage_bytes", "SAVE_TOL_POSITION",
           "SAVE_TOL_DEG", "TEMP_SUFFIX", "ROTATION_OFFSET", "file_bytes", "sections_bytes", "SECTION_HEADER_BYTES"]

MAGIC = b"SASS"
#: 1.1 gave header byte 27 (reserved zero in 1.0) the decoder; 1.0 files read as sign.
#: 1.2 gave header byte 44 (reserved zero before) the rotation representation; older
#: files read as the canonical quaternion.
FORMAT_VERSION = (1, 2)
#: Offset of the rotation byte in the header (``sasse.codec.ROTATION_CODES``).
ROTATION_OFFSET = 44
HEADER_BYTES = 64
_ENCODINGS = ENCODING_CODES
_STORAGE = {"float16": 0, "float32": 1}
_DECODERS = {name: i for i, name in enumerate(DECODERS)}
DESCRIPTOR_KINDS = {"external": 0, "vlad": 1, "fisher": 2}
#: Section flag bit 0: a reader that does not know the tag must refuse the file.
REQUIRED = 1
#: Tags the writer owns: ``extra_sections`` may not use them.
RESERVED_TAGS = (b"ROUT", b"PART", b"META")
#: Optional sections a file carries for `sasse update` only, beyond its budget: the
#: training statistics and the landmark pool (sasse.scale.incremental); `sasse strip`
#: removes them and ``describe`` counts the model without them.
UPDATE_SECTIONS = ("STAT", "LMPL")
#: Save check (module docstring): tolerated 90th-percentile pose change on the check
#: sample, as a fraction of the training position extent, and in degrees.
SAVE_TOL_POSITION = 0.05
SAVE_TOL_DEG = 5.0
#: Temporary files of a save are ``.<name>.<pid>-<random>`` + this suffix, beside the
#: target; a later save to the same folder removes those whose process is gone.
TEMP_SUFFIX = ".sasse-tmp"


class ModelSaveError(ValueError):
    """A model that must not be written: ``.path`` the target, ``.cause`` one of
    "overflow", "unloadable", "rounding", "target", "sections"; nothing was written."""

    def __init__(self, path, cause, message):
        super().__init__(f"{path}: not saved: {message}")
        self.path = str(path)
        self.cause = cause


def _check_extra_sections(extra_sections, allow_required: bool = False) -> list:
    """``(tag, body, flags)`` triples with 4 printable-ASCII tags, none reserved, none
    repeated, and (unless ``allow_required``, for test files of a future minor) no
    required flag: this reader would refuse such a file."""
    out, seen = [], set()
    for item in extra_sections:
        try:
            tag, body, flags = item
        except (TypeError, ValueError):
            raise ValueError(f"extra_sections entries must be (tag, body, flags), got {item!r}") from None
        if isinstance(tag, str):
            tag = tag.encode("ascii", "replace")
        if not isinstance(tag, bytes) or len(tag) != 4 or not all(0x20 < c < 0x7f for c in tag):
            raise ValueError(f"section tag must be 4 printable ASCII bytes, got {tag!r}")
        if tag in RESERVED_TAGS:
            raise ValueError(f"section tag {tag.decode()!r} is reserved for the writer "
                             f"({', '.join(t.decode() for t in RESERVED_TAGS)})")
        if tag in seen:
            raise ValueError(f"duplicate section tag {tag.decode()!r}: the reader refuses repeated tags")
        if isinstance(flags, bool) or not isinstance(flags, (int, np.integer)) or not 0 <= flags < 2**32:
            raise ValueError(f"section {tag.decode()!r} flags must be an integer in [0, 2^32), got {flags!r}")
        if flags & REQUIRED and not allow_required:
            raise ValueError(f"section {tag.decode()!r} has the required flag (1), which no reader of this "
                             f"format knows: the file could not be loaded")
        seen.add(tag)
        out.append((tag, bytes(body), int(flags)))
    return out


def _section(tag: bytes, body: bytes, flags: int = 0) -> bytes:
    if len(tag) != 4:
        raise ValueError(f"section tag must be 4 bytes, got {tag!r}")
    pad = (-len(body)) % 8
    return tag + struct.pack("<IQ", flags, len(body)) + body + b"\0" * pad


def _weights(a: np.ndarray, storage: str) -> bytes:
    return np.ascontiguousarray(a, dtype="<f2" if storage == "float16" else "<f4").tobytes()


def encode_model(arrays: dict, metadata: dict | None = None, descriptor: str = "external",
                 extra_sections=(), version=FORMAT_VERSION) -> bytes:
    """Bytes of a model file from :meth:`SASSE.export_arrays` output.

    ``extra_sections``: ``(tag, body, flags)`` triples appended after the parts; tags
    are 4 printable ASCII bytes, not reserved (``RESERVED_TAGS``), not repeated.
    """
    if descriptor not in DESCRIPTOR_KINDS:
        raise ValueError(f"descriptor must be one of {tuple(DESCRIPTOR_KINDS)}, got {descriptor!r}")
    extra_sections = _check_extra_sections(extra_sections, allow_required=True)
    storage = arrays["storage"]
    k = len(arrays["parts"])
    d = int(arrays["dim"])
    rotation = arrays.get("rotation", "quaternion")
    L = label_dim(arrays["encoding"], arrays["bits"], rotation)
    sections = []
    if k > 1:
        sections.append(_section(b"ROUT", _weights(arrays["router"], storage), REQUIRED))
    for j, p in enumerate(arrays["parts"]):
        r = p["W"].shape[1]
        body = b"".join([
            struct.pack("<IIII", j, r, L, 0),
            _weights(p["W"], storage), _weights(p["Z"], storage),
            np.ascontiguousarray(p["c"], "<f4").tobytes(), np.ascontiguousarray(p["mu"], "<f4").tobytes(),
            np.ascontiguousarray(p["lo"], "<f8").tobytes(), np.ascontiguousarray(p["hi"], "<f8").tobytes(),
            np.ascontiguousarray(p["center"], "<f8").tobytes(),
        ])
        sections.append(_section(b"PART", body, REQUIRED))
    if metadata is not None:
        try:
            meta = json.dumps(metadata, sort_keys=True, allow_nan=False)
        except (TypeError, ValueError) as e:
            raise ValueError(f"metadata must be strict JSON (no NaN or Infinity): {e}") from None
        sections.append(_section(b"META", meta.encode("utf-8")))
    for tag, body, flags in extra_sections:
        sections.append(_section(tag, body, flags))
    payload = b"".join(sections)
    head = struct.pack("<4sHHIIIIBBBBIQI", MAGIC, version[0], version[1], HEADER_BYTES, d, k,
                       int(arrays["bits"]), _ENCODINGS[arrays["encoding"]], _STORAGE[storage],
                       DESCRIPTOR_KINDS[descriptor], _DECODERS[arrays.get("decoder", "sign")],
                       len(sections), len(payload),
                       zlib.crc32(payload))
    head += b"\0" * (ROTATION_OFFSET - len(head))
    head += bytes([ROTATION_CODES[rotation]])
    head += b"\0" * (60 - len(head))
    head += struct.pack("<I", zlib.crc32(head))
    assert len(head) == HEADER_BYTES
    return head + payload


def check_target(path) -> Path:
    """The file a save to ``path`` replaces (``path`` with symlinks resolved), after
    refusing what a save must not replace.  Policy:

    * a symlink is written *through*: its target is replaced, the link stays a link;
    * a FIFO, a device, a socket or a directory is refused (``ModelSaveError``, cause
      "target"): renaming a file over it would replace the special file;
    * a file with more than one hard link is refused: an atomic rename would break the
      link (the other names would keep the old model);
    * the parent folder must exist and be writable.
    """
    path = Path(os.fspath(path))
    real = Path(os.path.realpath(path))
    try:
        st = os.stat(real)
    except FileNotFoundError:
        st = None
    except OSError as e:
        raise ModelSaveError(path, "target", f"cannot inspect the target: {e.strerror}") from None
    if st is not None:
        if stat.S_ISDIR(st.st_mode):
            raise ModelSaveError(path, "target", "is a directory, expected a model file path")
        if not stat.S_ISREG(st.st_mode):
            kind = ("a FIFO" if stat.S_ISFIFO(st.st_mode) else "a character device" if stat.S_ISCHR(st.st_mode)
                    else "a block device" if stat.S_ISBLK(st.st_mode) else "a socket" if stat.S_ISSOCK(st.st_mode)
                    else "not a regular file")
            raise ModelSaveError(path, "target", f"is {kind}; a model is saved only over a regular file")
        if st.st_nlink > 1:
            raise ModelSaveError(path, "target", f"has {st.st_nlink} hard links; saving would break them "
                                                 "(the other names would keep the old model)")
    parent = real.parent
    if not parent.is_dir():
        raise ModelSaveError(path, "target", f"folder {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ModelSaveError(path, "target", f"folder {parent} is not writable")
    return real


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_stale_temps(folder, name: str | None = None) -> list:
    """Remove ``.<name>.<pid>-<hex>.sasse-tmp`` files (any name when None) of writes
    whose process is gone (killed by SIGKILL); returns the removed paths.  Used by the
    model save and by the feature cache."""
    removed = []
    prefix = "." if name is None else f".{name}."
    try:
        entries = os.listdir(folder)
    except OSError:
        return removed
    for e in entries:
        if not (e.startswith(prefix) and e.endswith(TEMP_SUFFIX)):
            continue
        pid = e[len(prefix):-len(TEMP_SUFFIX)].rsplit(".", 1)[-1].split("-", 1)[0]
        if pid.isdigit() and not _pid_alive(int(pid)):
            try:
                os.unlink(os.path.join(folder, e))
                removed.append(os.path.join(folder, e))
            except FileNotFoundError:
                pass
    return removed


@contextlib.contextmanager
def removed_on_failure(tmp):
    """Remove the file ``tmp`` (if it exists) when the block raises anything,
    KeyboardInterrupt included, then re-raise."""
    try:
        yield
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


class _Signalled(BaseException):
    def __init__(self, signum):
        super().__init__(signum)
        self.signum = signum


def _open_temp(folder: Path, tmp: Path):
    """``(fd, named)``: an anonymous file in ``folder`` (Linux ``O_TMPFILE``: nothing to
    leave behind if the process dies while writing), or else the named file ``tmp``."""
    flags = os.O_WRONLY | getattr(os, "O_CLOEXEC", 0)
    if hasattr(os, "O_TMPFILE") and os.path.isdir("/proc/self/fd"):
        try:
            return os.open(folder, flags | os.O_TMPFILE, 0o600), False
        except OSError:
            pass                                    # filesystem without O_TMPFILE
    return os.open(tmp, flags | os.O_CREAT | os.O_EXCL, 0o600), True


def _link_anonymous(fd: int, tmp: Path) -> None:
    # linkat(AT_SYMLINK_FOLLOW) on /proc/self/fd/N; a dir fd makes os.link call linkat
    # (with neither, it calls link(2), which does not follow the /proc link).
    dfd = os.open(tmp.parent, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        os.link(f"/proc/self/fd/{fd}", tmp.name, dst_dir_fd=dfd, follow_symlinks=True)
    finally:
        os.close(dfd)


def _atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to a temporary file beside ``path``, fsync, then rename over it.

    A failure at any point leaves an existing file at ``path`` untouched and removes the
    temporary file: exceptions, KeyboardInterrupt (SIGINT) and, in the main thread,
    SIGTERM (when its disposition is the default: caught for the duration of the write,
    the temp file removed, then the signal re-raised, so the process still dies of it).  SIGKILL cannot be caught: on Linux the
    bytes go to an anonymous ``O_TMPFILE`` file that vanishes with the process, and get
    the temp name only between the fsync and the rename; elsewhere (or where the
    filesystem lacks O_TMPFILE) the temp file is named from the start.  Either way its
    name (``.<name>.<pid>-<hex>.sasse-tmp``) lets the next save into that folder remove
    it (:func:`clean_stale_temps`).  Symlinks and special files: :func:`check_target`.
    """
    target = check_target(path)
    clean_stale_temps(target.parent, target.name)
    try:
        mode = target.stat().st_mode & 0o777        # keep an existing file's permissions
    except FileNotFoundError:
        umask = os.umask(0)
        os.umask(umask)
        mode = 0o666 & ~umask                       # what open() would have given
    tmp = target.parent / f".{target.name}.{os.getpid()}-{secrets.token_hex(4)}{TEMP_SUFFIX}"
    # Only a default SIGTERM (terminate at once) is caught: an ignored one stays ignored,
    # and a Python handler that raises unwinds through removed_on_failure anyway.
    main = (threading.current_thread() is threading.main_thread()
            and signal.getsignal(signal.SIGTERM) == signal.SIG_DFL)

    def on_term(signum, frame):
        raise _Signalled(signum)

    if main:
        signal.signal(signal.SIGTERM, on_term)
    try:
        with removed_on_failure(tmp):
            fd, named = _open_temp(target.parent, tmp)
            try:
                os.fchmod(fd, mode)
                with os.fdopen(fd, "wb", closefd=False) as f:
                    f.write(data)
                    f.flush()
                    os.fsync(f.fileno())
                if not named:                   # give the anonymous file its temp name now
                    _link_anonymous(fd, tmp)
            finally:
                os.close(fd)
            os.replace(tmp, target)
    except _Signalled as e:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        main = False
        signal.raise_signal(e.signum)              # terminate, as the signal would have
        raise SystemExit(128 + e.signum) from None  # not reached
    finally:
        if main:
            signal.signal(signal.SIGTERM, signal.SIG_DFL)


def default_metadata(estimator, dataset: str | None = None) -> dict:
    from sasse import __version__

    return {
        "library": "sasse",
        "library_version": __version__,
        "created_unix": int(time.time()),
        "dataset": dataset,
        "descriptor": {"kind": "external"},
        "training_params": {k: v for k, v in estimator.get_params().items()
                            if isinstance(v, (int, float, str, bool, type(None)))},
        "parts": [{"n_samples": p.n_samples, "r": int(p.columns.size),
                   "selection_objective": float(p.objective / p.label_norm) if p.label_norm > 0 else 0.0}
                  for p in estimator.parts_],
    }


def _pose_change(a, b):
    """Position (metres) and rotation (degrees) differences of two pose arrays (n, 7)."""
    t = np.linalg.norm(a[:, 4:] - b[:, 4:], axis=1)
    dot = np.clip(np.abs(np.sum(a[:, :4] * b[:, :4], axis=1)), 0.0, 1.0)
    return t, np.degrees(2.0 * np.arccos(dot))


def verify(data: bytes, estimator, path="<bytes>") -> "_core.Model":
    """The model ``data`` encodes, read back by the C++ reader and checked against the
    estimator in memory (module docstring, steps 2-3); raises :class:`ModelSaveError`."""
    try:
        m = _core.Model.from_bytes(data, os.fspath(path))
    except ValueError as e:
        raise ModelSaveError(path, "unloadable", f"the encoded file would not load: {e}") from None
    X = getattr(estimator, "check_X_", None)
    if X is None or len(X) == 0:
        raise ModelSaveError(path, "unloadable", "the estimator has no check sample (check_X_); refit it "
                                                 "with this version of sasse")
    ref = estimator.core_model("float32").predict_batch(X)
    got = m.predict_batch(X)
    t, r = _pose_change(got, ref)
    lo = np.min([p.lo[-3:] for p in estimator.parts_], axis=0)
    hi = np.max([p.hi[-3:] for p in estimator.parts_], axis=0)
    extent = max(float(np.linalg.norm(hi - lo)), 1e-9)
    t90, r90 = float(np.percentile(t, 90)), float(np.percentile(r, 90))
    if t90 > SAVE_TOL_POSITION * extent or r90 > SAVE_TOL_DEG:
        zero = [float(np.mean((np.asarray(p.W).astype(m.storage) == 0) & (p.W != 0))) for p in estimator.parts_]
        raise ModelSaveError(
            path, "rounding",
            f"{m.storage} rounding changes the predictions on the training descriptors: 90th percentile "
            f"{t90:.3g} m / {r90:.3g} deg, tolerance {SAVE_TOL_POSITION * extent:.3g} m "
            f"({SAVE_TOL_POSITION:.0%} of the {extent:.3g} m extent) / {SAVE_TOL_DEG:g} deg "
            f"({max(zero):.0%} of a part's non-zero W rounds to 0); "
            + ("save with dtype='float32', or rescale the descriptors" if m.storage == "float16"
               else "rescale the descriptors"))
    return m


def _check_finite_weights(arrays, path):
    dtype = arrays["storage"]
    limit = float(np.finfo(dtype).max)
    named = [("router", None, arrays["router"])] + [
        (name, j, p[name]) for j, p in enumerate(arrays["parts"]) for name in ("W", "Z", "c")]
    for name, j, a in named:
        a = np.asarray(a)
        bad = ~np.isfinite(a)
        if bad.any():
            where = name if j is None else f"{name} of part {j}"
            raise ModelSaveError(
                path, "overflow",
                f"{int(bad.sum()):,} values of {where} overflow {dtype} (beyond ±{limit:.6g})"
                + ("; save with dtype='float32'" if dtype == "float16" else "; rescale the descriptors"))


def save(estimator, path, dtype: str | None = None, metadata: dict | None = None,
         dataset: str | None = None, descriptor: str = "external", extra_sections=()) -> Path:
    """Write a fitted estimator to ``path`` atomically; returns the path.

    ``dtype`` defaults to the estimator's ``dtype`` (what its ``predict`` uses), so the
    file predicts what the estimator does.  ``metadata`` (JSON-serializable) is merged
    over the default metadata (training parameters, library version, dataset name).
    The model is encoded and verified in memory first (module docstring); nothing is
    written, and an existing file is kept, when a check fails (:class:`ModelSaveError`).
    """
    path = Path(os.fsdecode(os.fspath(path)))
    check_target(path)
    data = _encode_for_save(estimator, path, dtype, metadata, dataset, descriptor, extra_sections)
    verify(data, estimator, path)
    _atomic_write(path, data)
    return path


def _encode_for_save(estimator, path, dtype, metadata, dataset, descriptor, extra_sections) -> bytes:
    """The bytes :func:`save` writes (before its read-back check)."""
    extra_sections = _check_extra_sections(extra_sections)
    if dtype is None:
        dtype = getattr(estimator, "dtype", "float16")
    meta = default_metadata(estimator, dataset)
    if metadata:
        meta.update(metadata)
    arrays = estimator.export_arrays(dtype)
    _check_finite_weights(arrays, path)
    return encode_model(arrays, meta, descriptor, extra_sections)


def file_bytes(estimator, dtype: str | None = None, metadata: dict | None = None, dataset: str | None = None,
               descriptor: str = "external", extra_sections=()) -> int:
    """Bytes on disk of the file :func:`save` would write with these arguments: the
    header, the section table (16 bytes a section), every body and its padding to 8
    bytes, the metadata JSON.  What a storage budget bounds (``budget_bytes=``,
    ``--budget``)."""
    return len(_encode_for_save(estimator, "<size>", dtype, metadata, dataset, descriptor, extra_sections))


#: Bytes a section takes in the file besides its body: tag, flags and length.
SECTION_HEADER_BYTES = 16


def sections_bytes(sections) -> int:
    """Bytes on disk of ``(tag, body, flags)`` sections appended to a file: each body with
    its 16-byte section header and its padding to a multiple of 8 bytes."""
    return sum(SECTION_HEADER_BYTES + len(body) + (-len(body)) % 8 for _, body, _ in sections)


def storage(model, descriptor=None) -> dict:
    """Bytes that a model file's parameters take at their stored dtype: ``W``, ``Z``,
    ``router`` (at the weight dtype), ``biases`` (float32), ``bounds`` (float64),
    ``model`` (their sum, the pose regressor), ``descriptor`` (the codebook / GMM the
    file stores, float32), ``total`` = model + descriptor, and ``dtype``.

    ``model``: a loaded :class:`sasse._core.Model`, a fitted ``SASSE`` (counted at its
    ``dtype``, what ``save`` writes) or a :class:`sasse.Localizer`; ``descriptor``: an
    :class:`ImageDescriptor`, or None (a Localizer brings its own).  Section headers,
    the file header and padding are not parameters (``file_bytes`` in :func:`describe`).
    ``landmarks``: bytes of the landmark map's sections (``CAMK``, ``LMPQ``, ``LMKS``
    bodies; 0 without a map), kept apart from ``total`` (the SASSE part); ``all`` =
    total + landmarks.
    This is the one storage count of train, info, eval, Localizer and the experiments.
    """
    landmarks = 0
    if hasattr(model, "core") and hasattr(model, "descriptor"):          # a Localizer
        descriptor = model.descriptor if descriptor is None else descriptor
        lm = getattr(model, "landmarks", None)
        landmarks = 0 if lm is None else int(lm.storage_bytes()["total"])
        model = model.core
    elif isinstance(model, _core.Model):
        tags = ("CAMK", "LMPQ", "LMKS")
        sections = {(t.decode() if isinstance(t, bytes) else t): b for t, b in model.extra_sections.items()}
        if "LMKS" in sections:
            landmarks = sum(len(sections[t]) for t in tags if t in sections)
    if not isinstance(model, _core.Model):
        model = model.core_model(getattr(model, "dtype", "float16"))
    st = dict(model.storage_bytes())
    st["model"] = st.pop("total")
    st["descriptor"] = 0 if descriptor is None else int(descriptor.parameter_bytes(False))
    st["total"] = st["model"] + st["descriptor"]
    st["landmarks"] = landmarks
    st["all"] = st["total"] + landmarks
    st["dtype"] = model.storage
    return st


def paper_storage_bytes(d: int, k: int, r, bits: int, label_dim: int) -> int:
    """The paper's Eq. final_storage at 8 bytes a number, per-part r allowed:
    ``8 (sum_j r_j (d + L) + (k - 1)(d + 1))`` with L = 7b (= ``8 (k r (d + 7b) + (k-1)(d+1))``)."""
    return 8 * (sum(int(x) * (d + label_dim) for x in r) + (k - 1) * (d + 1))


def _descriptor_of(m):
    if m.descriptor_kind == "external":
        return None
    from sasse.features.descriptor import ImageDescriptor

    return ImageDescriptor.from_model(m)


def describe(path) -> dict:
    """Dimensions, per-part storage in bytes, the paper's formula and the file size:
    ``file_bytes`` on disk, ``model_file_bytes`` without the sections a file kept for
    updates carries beyond its budget (the training statistics ``STAT`` and the
    landmark pool ``LMPL``; what ``sasse strip`` writes), ``update_bytes`` theirs."""
    path = Path(os.fsdecode(os.fspath(path)))
    m = load(path)
    k, d = m.num_parts, m.dim
    w = 2 if m.storage == "float16" else 4
    L = m.label_dim
    parts = []
    for j in range(k):
        r = m.rank(j)
        parts.append({"part": j, "r": r, "W": d * r * w, "Z": r * L * w, "biases": 4 * (r + L),
                      "bounds": 3 * n_components(m.rotation) * 8})
    st = storage(m, _descriptor_of(m))
    size = path.stat().st_size
    stat_bytes = sum(sections_bytes([(t, b, 0)]) for t, b in m.extra_sections.items()
                     if (t.decode() if isinstance(t, bytes) else t) in UPDATE_SECTIONS)
    return {
        "path": str(path), "file_bytes": size, "model_file_bytes": size - stat_bytes, "update_bytes": stat_bytes,
        "dim": d, "parts": k,
        "encoding": m.encoding, "rotation": m.rotation, "bits": m.bits, "decoder": m.decoder, "label_dim": L, "storage": m.storage,
        "descriptor": m.descriptor_kind, "kernel": m.kernel, "storage_bytes": st, "per_part": parts,
        "paper_formula_bytes": paper_storage_bytes(d, k, [p["r"] for p in parts], m.bits, L),
        "paper_formula_at_storage_dtype": st["W"] + st["Z"] + st["router"],
        "extra_sections": {t: len(b) for t, b in m.extra_sections.items()},
        "metadata": m.metadata,
    }


def load(path) -> "_core.Model":
    """Load a model file (str, bytes or os.PathLike) through the C++ reader; raises
    :class:`sasse.FormatError` for content, an ``OSError`` subclass for a path that
    cannot be opened (FileNotFoundError, PermissionError, IsADirectoryError, ELOOP)."""
    return _core.Model.load(path)
