"""The campaign's oracle: every mutated file goes through the library's strictest
public loading path in a child process (a crash or a hang is a finding, not a dead
pytest), and its verdict and content are compared with :mod:`reference_parser`.

:func:`strict_load` is the one place that names the library's readers: the C++ model
reader alone (``sasse.Model.load``, which runs the section table's parser on every known
section at load), then the section bindings (``_core.descriptor_section``,
``landmark_sections``, ``stat_section``, ``landmark_pool_section``, ``local_features(model)``) for the content
the comparison needs.  No Python reader is involved.
"""
from __future__ import annotations

import hashlib
import json
import os
import queue
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np

#: The typed errors a refusal may raise (names: the child reports the class name).
#: Every refusal of a file's content is a ``sasse.FormatError`` naming the byte offset.
ALLOWED_ERRORS = ("FormatError",)
PER_FILE_TIMEOUT_S = 20.0
WORKER = Path(__file__).with_name("_worker.py")


def strict_load(path):
    """``(model, content)`` of a model file through the C++ reader, or its exception;
    ``content`` holds what the section bindings return: ``descriptor``, ``landmarks``,
    ``stat``, ``pool`` (each None without the section) and ``kinds`` (the file's user rows)."""
    from sasse import _core

    m = _core.Model.load(path)          # the C++ reader alone (sasse.load now builds a Localizer)
    content = {"descriptor": _core.descriptor_section(m), "landmarks": _core.landmark_sections(m),
               "stat": _core.stat_section(m), "pool": _core.landmark_pool_section(m), "kinds": [r for r in _core.local_features(m) if r["user"]]}
    return m, content


# ------------------------------------------------------------------- summaries
def digest(a) -> str | None:
    """Shape, dtype and SHA-256 of an array's bytes (None stays None)."""
    if a is None:
        return None
    a = np.ascontiguousarray(a)
    if a.dtype.kind == "f":
        a = a + a.dtype.type(0)          # -0.0 and 0.0 are one value
    return f"{a.shape}|{a.dtype.str}|{hashlib.sha256(a.tobytes()).hexdigest()[:24]}"


def _f32(a):
    return digest(np.asarray(a, "<f4"))


def _f64(a):
    return digest(np.asarray(a, "<f8"))


#: OpenCV's default octaves of the kinds that have them (LOCF 0xFFFFFFFF means these).
DEFAULT_OCTAVES = {0: 3, 1: 3, 3: 4, 4: 3, 5: 3}
STAT_PART_ARRAYS = ("mean_x", "mean_y", "Sxx", "Sxy", "Syy", "lo", "hi", "qq", "tsum")
#: LMPL's documented JSON members and arrays (docs/model-format.md).
POOL_MEMBERS = ("n", "dim", "n_frames", "n_landmarks", "pq_m", "pq_bits", "min_per_frame", "max_features", "seed",
                "observations", "map_bytes", "voxel", "source")
POOL_ARRAYS = ("positions", "descriptors", "counts", "frame_offsets", "frames")


def _scales(local, octaves, downscale):
    if octaves is not None and DEFAULT_OCTAVES.get(local) == octaves:
        octaves = None
    return [octaves, downscale]


def _stat_summary(head, arrays):
    """The STAT content from its JSON header and ``{name: array}`` (arrays as stored)."""
    k = head["k"]
    return {"k": k, "d": head["d"], "L": head["L"], "n": [int(x) for x in head["n"]],
            "part_seeds": [int(x) for x in head["part_seeds"]], "params": json.dumps(head["params"], sort_keys=True),
            "centers": _f64(arrays["centers"]), "router": _f64(arrays["router"]),
            "labels": digest(np.asarray(arrays["labels"], "<i8")),
            "parts": [[_f64(np.ravel(arrays[f"{j}.{n}"])) for n in STAT_PART_ARRAYS] for j in range(k)]}


def _pool_summary(head, arrays):
    """The LMPL content: its documented members (voxel as a float) and arrays as stored."""
    members = [float(head[k]) if k == "voxel" else head[k] for k in POOL_MEMBERS]
    return [members, [digest(np.asarray(arrays[k])) for k in POOL_ARRAYS]]


def _descriptor_summary(dsc, octaves, downscale):
    arrays = [_f32(dsc["codebook"])] if dsc["kind"] == "vlad" else \
        [_f32(dsc["weights"]), _f32(dsc["means"]), _f32(dsc["variances"])]
    return ([dsc["kind"], int(dsc["options"]), int(dsc["local"]), int(dsc["max_features"]), int(dsc["orb_levels"]),
             arrays], _scales(dsc["local"], octaves, downscale))


def _landmark_summary(lm):
    return [[int(lm["width"]), int(lm["height"]), float(lm["fx"]), float(lm["fy"]), float(lm["cx"]),
             float(lm["cy"])], int(lm["max_features"]), int(lm["feature"]), _f64(lm["centre"]),
            digest(np.asarray(lm["positions16"], "<f2")), digest(np.asarray(lm["codes"], np.uint8)),
            digest(np.asarray(lm["codebook"], "<f2"))]


def summary_of_library(m, content) -> dict:
    """What the library loaded (``strict_load``'s model and content), in the terms of
    :func:`summary_of_reference`."""
    s = {"d": m.dim, "k": m.num_parts, "bits": m.bits, "encoding": m.encoding, "storage": m.storage,
         "decoder": m.decoder, "rotation": m.rotation, "descriptor_kind": m.descriptor_kind,
         "router": _f32(m.router) if m.num_parts > 1 else None,
         "parts": [[_f32(p.W), _f32(p.Z), _f32(p.c), _f32(p.mu), _f64(p.lo), _f64(p.hi), _f64(p.center)]
                   for p in m.parts],
         "meta": json.dumps(m.metadata, sort_keys=True),
         "extra": {t: hashlib.sha256(bytes(b)).hexdigest()[:24] for t, b in m.extra_sections.items()},
         "descriptor": None, "scales": None, "landmarks": None, "stat": None, "pool": None,
         "kinds": sorted([int(r["code"]), r["name"], int(r["dim"]), bool(r["binary"])] for r in content["kinds"])}
    dsc = content["descriptor"]
    if dsc is not None:
        s["descriptor"], s["scales"] = _descriptor_summary(dsc, dsc["octaves"], dsc["downscale"])
    if content["landmarks"] is not None:
        s["landmarks"] = _landmark_summary(content["landmarks"])
    if content["stat"] is not None:
        s["stat"] = _stat_summary(content["stat"]["header"], content["stat"]["arrays"])
    if content["pool"] is not None:
        s["pool"] = _pool_summary(content["pool"]["header"], content["pool"]["arrays"])
    return s


def summary_of_reference(ref: dict) -> dict:
    h = ref["header"]
    s = {"d": h["d"], "k": h["k"], "bits": h["bits"], "encoding": h["encoding"], "storage": h["storage"],
         "decoder": h["decoder"], "rotation": h["rotation"], "descriptor_kind": h["descriptor"],
         "router": _f32(ref["router"]) if ref["router"] is not None else None,
         "parts": [[_f32(p["W"]), _f32(p["Z"]), _f32(p["c"]), _f32(p["mu"]), _f64(p["lo"]), _f64(p["hi"]),
                    _f64(p["center"])] for p in ref["parts"]],
         "meta": json.dumps(ref["meta"] or {}, sort_keys=True),
         "extra": {t.decode(): hashlib.sha256(b).hexdigest()[:24] for t, b in ref["extra"].items()},
         "descriptor": None, "scales": None, "landmarks": None, "stat": None, "pool": None,
         "kinds": sorted([r["code"], r["name"], r["dim"], r["binary"]] for r in ref["kinds"])}
    dsc = ref["descriptor"]
    if dsc is not None:
        lc = ref["locf"] or {"octaves": None, "downscale": 1}
        s["descriptor"], s["scales"] = _descriptor_summary(dsc, lc["octaves"], lc["downscale"])
    if ref["landmarks"] is not None:
        s["landmarks"] = _landmark_summary(ref["landmarks"])
    st = ref["stat"]
    if st is not None:
        s["stat"] = _stat_summary(st, st["arrays"])
    if ref["pool"] is not None:
        s["pool"] = _pool_summary(ref["pool"]["header"], ref["pool"]["arrays"])
    return s


def differences(a: dict, b: dict) -> list:
    return [k for k in a if a[k] != b.get(k)]


# ----------------------------------------------------------------- the child runs
def run_files(paths, timeout=PER_FILE_TIMEOUT_S, worker=WORKER) -> list:
    """One result dict per path, from child processes: ``status`` is ``accepted``,
    ``refused`` (``error_type``, ``message``), ``crash`` (the child died: ``signal``)
    or ``hang`` (no answer within ``timeout`` seconds); accepted files carry
    ``summary`` and ``roundtrip`` (None, or what went wrong).  After a crash or a hang
    a new child goes on with the next file."""
    paths = [os.fspath(p) for p in paths]
    results = [None] * len(paths)
    start = 0
    while start < len(paths):
        listing = Path(paths[start]).with_name(f"_batch_{start}.txt")
        listing.write_text("\n".join(paths[start:]) + "\n")
        errlog = open(listing.with_suffix(".err"), "w+")
        proc = subprocess.Popen([sys.executable, str(worker), str(listing)], stdin=subprocess.DEVNULL,
                                stdout=subprocess.PIPE, stderr=errlog, text=True, cwd=str(WORKER.parent))
        lines = queue.Queue()
        reader = threading.Thread(target=lambda: [lines.put(x) for x in proc.stdout] + [lines.put(None)],
                                  daemon=True)
        reader.start()
        current = start
        first = True
        while current < len(paths):
            try:
                line = lines.get(timeout=timeout + (60 if first else 0))   # the first waits for the imports
            except queue.Empty:
                proc.kill()
                proc.wait()
                results[current] = {"status": "hang", "path": paths[current]}
                current += 1
                break
            first = False
            if line is None:
                rc = proc.wait()
                errlog.seek(0)
                err = errlog.read()[-2000:]
                results[current] = {"status": "crash", "path": paths[current], "signal": -rc if rc < 0 else None,
                                    "returncode": rc, "stderr": err}
                current += 1
                break
            r = json.loads(line)
            results[current] = r
            current += 1
        else:
            proc.wait()
        reader.join(timeout=10)
        proc.stdout.close()
        errlog.close()
        listing.unlink()
        listing.with_suffix(".err").unlink()
        start = current
    return results
