"""The campaign's oracle: every mutated file goes through the library's strictest
public loading path in a child process (a crash or a hang is a finding, not a dead
pytest), and its verdict and content are compared with :mod:`reference_parser`.

:func:`strict_load` is the one place that names the library's readers.  Today it is
``Localizer.load`` (C++ container and VLAD codebook; Python FISH, LOCF and landmark
readers) plus the C++ per-section readers the bindings expose (``VladEncoder
.from_model``, ``landmarks.from_model``) and, with a ``STAT`` section, Python's
``read_stats``.  When every section reader is in C++, switch it to those alone.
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
#: ValueError covers what today's Python readers raise (``descriptor sections: ...``,
#: ``LandmarkSectionError``, ``StatsSectionError``, the C++ ``std::invalid_argument``);
#: the C++ container raises FormatError.
ALLOWED_ERRORS = ("FormatError", "LandmarkSectionError", "StatsSectionError", "ValueError")
#: Refusals that say the local feature needs an OpenCV this machine lacks (not a verdict).
ENVIRONMENT_ERRORS = ("FeatureUnavailableError",)
PER_FILE_TIMEOUT_S = 20.0
WORKER = Path(__file__).with_name("_worker.py")


def strict_load(path):
    """``(localizer, training stats or None)`` of a model file through the strictest
    public readers, or the reader's exception."""
    import sasse
    from sasse import _core

    loc = sasse.Localizer.load(path)
    m = loc.core
    secs = m.extra_sections
    if m.descriptor_kind == "vlad":
        _core.VladEncoder.from_model(m)
    if "LMKS" in secs:
        _core.landmarks.from_model(m)
    stats = None
    if "STAT" in secs:
        from sasse.scale.incremental import read_stats

        stats = read_stats(m, os.fspath(path))
    return loc, stats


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


DEFAULT_OCTAVES = {0: 3, 1: 3, 3: 4, 4: 3}


def _scales(local, octaves, downscale):
    if octaves is not None and DEFAULT_OCTAVES.get(local) == octaves:
        octaves = None
    return [octaves, downscale]


def _stat_summary(k, d, L, n, seeds, params, centers, router, labels, parts):
    """parts: per part (mean_x, mean_y, Sxx upper, Sxy, Syy upper, lo, hi, qq, tsum)."""
    return {"k": k, "d": d, "L": L, "n": [int(x) for x in n], "part_seeds": [int(x) for x in seeds],
            "params": json.dumps(params, sort_keys=True), "centers": _f64(np.reshape(centers, (k, -1))),
            "router": _f64(router), "labels": digest(np.asarray(labels, "<i8")),
            "parts": [[_f64(np.ravel(a)) for a in p] for p in parts]}


def summary_of_library(loc, stats) -> dict:
    """What the library loaded, in the terms of :func:`summary_of_reference`."""
    from sasse.features.local import LOCAL_CODES

    m = loc.core
    s = {"d": m.dim, "k": m.num_parts, "bits": m.bits, "encoding": m.encoding, "storage": m.storage,
         "decoder": m.decoder, "rotation": m.rotation, "descriptor_kind": m.descriptor_kind,
         "router": _f32(m.router) if m.num_parts > 1 else None,
         "parts": [[_f32(p.W), _f32(p.Z), _f32(p.c), _f32(p.mu), _f64(p.lo), _f64(p.hi), _f64(p.center)]
                   for p in m.parts],
         "meta": json.dumps(m.metadata, sort_keys=True),
         "extra": {t: hashlib.sha256(bytes(b)).hexdigest()[:24] for t, b in m.extra_sections.items()},
         "descriptor": None, "scales": None, "landmarks": None, "stat": None}
    if loc.descriptor is not None:
        agg, lf = loc.descriptor.aggregator, loc.descriptor.local
        local = LOCAL_CODES[lf.kind]
        if agg.kind == "vlad":
            opts = int(agg.intra_norm) | int(agg.power_norm) << 1 | int(agg.l2_norm) << 2
            arrays = [_f32(agg.codebook_)]
        else:
            opts = int(agg.power_norm) | int(agg.l2_norm) << 1
            arrays = [_f32(agg.weights_), _f32(agg.means_), _f32(agg.variances_)]
        s["descriptor"] = [agg.kind, opts, local, lf.max_features, lf.orb_levels, arrays]
        s["scales"] = _scales(local, lf.octaves, lf.downscale)
    if loc.landmarks is not None:
        lm = loc.landmarks
        i = lm.intrinsics
        s["landmarks"] = [[int(i["width"]), int(i["height"]), float(i["fx"]), float(i["fy"]), float(i["cx"]),
                           float(i["cy"])], int(lm.max_features), lm.feature, _f64(lm.centre),
                          digest(np.asarray(lm.positions16, "<f2")), digest(np.asarray(lm.codes, np.uint8)),
                          digest(np.asarray(lm.codebook, "<f2"))]
    if stats is not None:
        k = len(stats.stats)
        parts = []
        for st, p in zip(stats.stats, stats.poses):
            iu, iv = np.triu_indices(st.Sxx.shape[0]), np.triu_indices(st.Syy.shape[0])
            parts.append((st.mean_x, st.mean_y, st.Sxx[iu], st.Sxy, st.Syy[iv], p.lo, p.hi, p.qq, p.tsum))
        s["stat"] = _stat_summary(k, m.dim, stats.stats[0].mean_y.size if k else 0, [st.n for st in stats.stats],
                                  stats.part_seeds, stats.params, stats.centers, stats.router, stats.labels, parts)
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
         "descriptor": None, "scales": None, "landmarks": None, "stat": None}
    dsc = ref["descriptor"]
    if dsc is not None:
        arrays = [_f32(dsc["codebook"])] if dsc["kind"] == "vlad" else \
            [_f32(dsc["weights"]), _f32(dsc["means"]), _f32(dsc["variances"])]
        s["descriptor"] = [dsc["kind"], dsc["options"], dsc["local"], dsc["max_features"], dsc["orb_levels"], arrays]
        lc = ref["locf"] or {"octaves": None, "downscale": 1}
        s["scales"] = _scales(dsc["local"], lc["octaves"], lc["downscale"])
    lm = ref["landmarks"]
    if lm is not None:
        s["landmarks"] = [[lm["width"], lm["height"], lm["fx"], lm["fy"], lm["cx"], lm["cy"]], lm["max_features"],
                          {1: "rootsift"}.get(lm["feature"]), _f64(lm["centre"]), digest(lm["positions16"]),
                          digest(lm["codes"]), digest(lm["codebook"])]
    st = ref["stat"]
    if st is not None:
        a = st["arrays"]
        parts = [tuple(a[f"{j}.{n}"] for n in ("mean_x", "mean_y", "Sxx", "Sxy", "Syy", "lo", "hi", "qq", "tsum"))
                 for j in range(st["k"])]
        s["stat"] = _stat_summary(st["k"], st["d"], st["L"], st["n"], st["part_seeds"], st["params"], a["centers"],
                                  a["router"], a["labels"], parts)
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
