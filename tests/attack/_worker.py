"""Child process of the campaign: reads model paths from the file named by its
argument, one a line; for each
prints one JSON line: the verdict of :func:`oracle.strict_load`, the content summary of
an accepted file and its write-read round trip (load, write with the Python writers,
load again: same content, same predictions)."""
import json
import os
import sys
import tempfile
import traceback

import numpy as np

import oracle


def rewrite(m, content) -> bytes:
    """The bytes the Python writers give for what was loaded: the SASSE part, the
    descriptor (``ImageDescriptor.sections``), the landmark map
    (``LandmarkMapData.sections``), ``STAT`` (``stats_section``) and ``LMPL``
    (``pool_section`` of ``pool_from_model``); a section no
    Python writer writes (``LKND``, a descriptor or map of a kind this package does
    not extract) is copied verbatim."""
    from sasse import model_io
    from sasse.features.descriptor import ImageDescriptor
    from sasse.landmarks.mapfile import LandmarkMapData
    from sasse.scale.incremental import pool_from_model, pool_section, stats_from_model, stats_section

    arrays = {"encoding": m.encoding, "rotation": m.rotation, "bits": m.bits, "dim": m.dim, "storage": m.storage,
              "decoder": m.decoder, "router": np.asarray(m.router, np.float32),
              "parts": [dict(W=np.asarray(p.W), c=np.asarray(p.c), Z=np.asarray(p.Z), mu=np.asarray(p.mu),
                             lo=np.asarray(p.lo), hi=np.asarray(p.hi), center=np.asarray(p.center)) for p in m.parts]}
    consumed, extra = set(), []
    if content["descriptor"] is not None:
        try:
            desc = ImageDescriptor.from_model(m)   # the descriptor's writers (VLAD / FISH, LOCF)
        except ValueError:                          # a kind with no extractor here: verbatim
            desc = None
        if desc is not None:
            extra += desc.sections()
            consumed |= {"VLAD", "FISH", "LOCF"}
    if content["landmarks"] is not None:
        try:
            lm = LandmarkMapData.from_model(m)
        except ValueError:                          # a user's feature: verbatim
            lm = None
        if lm is not None:           # the file's LKND is copied verbatim (it may hold more rows)
            extra += [sec for sec in lm.sections() if sec[0] != b"LKND"]
            consumed |= {"CAMK", "LMPQ", "LMKS"}
    if content["stat"] is not None:
        extra.append(stats_section(stats_from_model(m), m.dim, m.label_dim))
        consumed.add("STAT")
    if content["pool"] is not None:
        extra.append(pool_section(*pool_from_model(m)))
        consumed.add("LMPL")
    extra += [(t.encode(), bytes(b), 0) for t, b in m.extra_sections.items() if t not in consumed]
    return model_io.encode_model(arrays, m.metadata if m.metadata_json else None, m.descriptor_kind, extra)


def one(path):
    try:
        m, content = oracle.strict_load(path)
    except Exception as e:          # the parent judges the type
        return {"status": "refused", "error_type": type(e).__name__, "message": str(e)[:400],
                "trace": traceback.format_exc()[-1500:]}
    r = {"status": "accepted", "summary": oracle.summary_of_library(m, content), "roundtrip": None}
    try:
        data = rewrite(m, content)
        with tempfile.NamedTemporaryFile(suffix=".sasse", delete=False) as f:
            f.write(data)
        try:
            m2, content2 = oracle.strict_load(f.name)
        finally:
            os.unlink(f.name)
        s1, s2 = dict(r["summary"]), oracle.summary_of_library(m2, content2)
        s1.pop("extra"), s2.pop("extra")
        diff = oracle.differences(s1, s2)
        X = np.random.default_rng(0).standard_normal((8, m.dim)).astype(np.float32)
        same = np.array_equal(m.predict_batch(X), m2.predict_batch(X), equal_nan=True)
        if diff or not same:
            r["roundtrip"] = f"after a write and a read: {diff} differ" + ("" if same else ", predictions differ")
    except Exception as e:
        r["roundtrip"] = f"{type(e).__name__}: {str(e)[:300]}"
    return r


def main():
    with open(sys.argv[1]) as f:
        listing = f.read().splitlines()
    for line in listing:
        path = line.rstrip("\n")
        if not path:
            continue
        r = one(path)
        r["path"] = path
        sys.stdout.write(json.dumps(r) + "\n")
        sys.stdout.flush()


if __name__ == "__main__":
    main()
