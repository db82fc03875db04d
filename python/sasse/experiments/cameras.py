"""``sasse experiment cameras DATASET``: a model trained on the mapping camera, queried
through other cameras.

DATASET is a built-in scene as ``render_dataset`` (``sasse render``) writes it, with its
depth images (the map's source).  The model is what ``sasse train DATASET --landmarks
depth --r 20`` makes (the library call, :func:`sasse.workflow.train`, on the training
split only; the recommended configuration, fixed).  The test trajectory is then rendered again, the same poses and the same
photometric noise, through each camera of :func:`query_cameras`:

* ``native``: the dataset's own test frames (the mapping camera);
* ``crop``: a second camera of another size and focal length, the central 0.8 of the
  field of view at 800 x 600 (focal x 1.5625 for the built-in 640 x 480 camera);
* ``fx-ne-fy``: the mapping camera's size with fx = 1.2 fy;
* ``opencv``: the mapping camera with OPENCV radial distortion k1 = -0.25, k2 = 0.05.

Every query goes through the one query path, ``sasse.load(model).localize(image,
camera=...)``, with the query camera given as its COLMAP string (``native``: no camera,
the mapping camera).  Reported per camera: the share
within 5 cm / 5 deg and its ratio to the native share, the median errors, the share of
frames reported refined, and the share of those refined frames that are more than 25 cm
or 5 deg off (a confident wrong pose).
"""
from __future__ import annotations

import csv
import json
import time
from pathlib import Path

import numpy as np

from sasse.experiments.registry import Section, register

__all__ = ["query_cameras", "built_in_scene", "camera_rows", "WRONG_M", "WRONG_DEG"]

#: A refined pose further off than this is a confident wrong one.
WRONG_M, WRONG_DEG = 0.25, 5.0
#: Render seed of the built-in scenes under /work/data and ``sasse render``'s default.
SEED = 0
#: The model: ``sasse train DATA --landmarks depth --r 20``, the recommended configuration
#: fixed (no selection search: the study is about the query camera, not the SASSE part).
TRAIN_R = 20


def query_cameras(native) -> dict:
    """name -> camera string of the study's query cameras, derived from the mapping
    camera ``native`` (a ``sasse._core.camera.Camera``; pinhole, as the built-in one)."""
    w, h = int(native.width), int(native.height)
    fx, fy, cx, cy = float(native.fx), float(native.fy), float(native.cx), float(native.cy)
    # the central 0.8 of the image, resized to 800 x 600 (pixel centres at integers)
    s = 800.0 / (0.8 * w)
    x0, y0 = 0.1 * w, 0.1 * h
    crop = (f"PINHOLE 800 {round(0.8 * h * s)} {fx * s:.17g} {fy * s:.17g} {(cx - x0 + 0.5) * s - 0.5:.17g} "
            f"{(cy - y0 + 0.5) * s - 0.5:.17g}")
    return {"native": native.to_string(),
            "crop": crop,
            "fx-ne-fy": f"PINHOLE {w} {h} {1.2 * fy:.17g} {fy:.17g} {cx:.17g} {cy:.17g}",
            "opencv": f"OPENCV {w} {h} {fx:.17g} {fy:.17g} {cx:.17g} {cy:.17g} -0.25 0.05 0 0"}


def built_in_scene(ds, seed: int = SEED) -> tuple:
    """(scene name, n_sequences, frames per sequence) of a dataset that ``render_dataset``
    wrote with ``seed``: the built-in scene whose test trajectory is the dataset's (within
    1e-6); ValueError otherwise."""
    from sasse.datasets.render import SCENES, _cached_room, sequence_trajectory

    if not len(ds) or not all(Path(p).is_file() for p in ds.image_paths[:1]):
        raise ValueError(f"{ds.name}: no images (the cameras study re-renders a built-in scene's test trajectory)")
    seqs = sorted(set(ds.sequences))
    counts = {s: int(np.sum(ds.sequences == s)) for s in seqs}
    frames = max(counts.values())
    test = ds.split("test")
    try:
        want = [(int(str(s).split("-")[-1]), test.poses[test.sequences == s]) for s in sorted(set(test.sequences))]
    except ValueError:
        raise ValueError(f"{ds.name}: its sequences are not named seq-NN as render_dataset names them") from None
    for name in SCENES:
        room = _cached_room(seed, name)
        ok = all(len(P) == frames and np.abs(sequence_trajectory(name, room, seed, n, len(seqs), frames)[0] - P).max()
                 < 1e-6 for n, P in want)
        if ok:
            return name, len(seqs), frames
    raise ValueError(f"{ds.name}: not a built-in scene rendered with seed {seed} (its test poses are no "
                     f"built-in trajectory); the cameras study re-renders the test trajectory, so it needs one")


def _localize(model_path, images, camera) -> dict:
    """Poses (n, 7), priors (n, 7), refined (n,), inliers (n,) and seconds (n,, the
    result's ``seconds_total``) of ``images`` through the one query path,
    ``Localizer.localize(image, camera=camera)`` (None: the mapping camera)."""
    import sasse

    loc = sasse.load(model_path)
    res = [loc.localize(str(im), camera=camera) for im in images]
    return {"pose": np.array([r.pose for r in res], float), "prior": np.array([r.prior for r in res], float),
            "refined": np.array([bool(r.refined) for r in res]), "inliers": np.array([r.num_inliers for r in res]),
            "seconds": np.array([r.seconds_total for r in res]), "path": "Localizer.localize(image, camera=...)"}


def _summary(scene, name, camera, res, truth) -> dict:
    from sasse.pose import rotation_error_deg, translation_error

    te, re = translation_error(res["pose"][:, 4:], truth[:, 4:]), rotation_error_deg(res["pose"][:, :4], truth[:, :4])
    pe = translation_error(res["prior"][:, 4:], truth[:, 4:])
    pr = rotation_error_deg(res["prior"][:, :4], truth[:, :4])
    ref = res["refined"].astype(bool)
    wrong = ref & ((te > WRONG_M) | (re > WRONG_DEG))
    share = float(np.mean((te < 0.05) & (re < 5.0)))
    return {"scene": scene, "camera": name, "camera_string": camera, "frames": int(len(truth)),
            "within_5cm_5deg": share,
            "median_cm": 100 * float(np.median(te)), "median_deg": float(np.median(re)),
            "prior_median_cm": 100 * float(np.median(pe)), "prior_median_deg": float(np.median(pr)),
            "refined": float(np.mean(ref)), "refined_wrong": int(wrong.sum()),
            "refined_wrong_share": float(wrong.sum() / max(int(ref.sum()), 1)),
            "median_inliers": float(np.median(res["inliers"])),
            "median_ms": 1e3 * float(np.median(res["seconds"])), "query_path": res["path"]}


def camera_rows(ds, work, *, step: int = 1, n_jobs: int = 1, model=None, seed: int = SEED, log=print) -> tuple:
    """(rows, model path) of the study on a built-in scene ``ds`` (a Dataset); ``work``
    holds the trained model and the re-rendered queries (reused when complete);
    ``step``: every step-th test frame; ``model``: a trained model file to use instead."""
    from sasse._core.camera import Camera
    from sasse.datasets import load_7scenes
    from sasse.datasets.camera import camera_of
    from sasse.datasets.render import render_dataset

    scene, n_seq, frames = built_in_scene(ds, seed)
    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    if model is None:
        model = work / f"model-{scene}.sasse"
        if not model.is_file():
            from sasse.workflow import train

            log(f"cameras: training on {ds.root} (sasse train --landmarks depth --r 20) -> {model}")
            t0 = time.perf_counter()
            train(ds.root, model, landmarks="depth", r=TRAIN_R, n_jobs=n_jobs, cache_dir=work / "train-cache", log=log)
            log(f"cameras: trained in {time.perf_counter() - t0:.0f} s")
    native = camera_of(ds.intrinsics, f"{ds.name}: the mapping camera")
    test = ds.split("test")
    q = np.arange(0, len(test), step)
    rows = []
    for name, line in query_cameras(native).items():
        if name == "native":
            images, camera = [test.image_paths[i] for i in q], None
            truth = test.poses[q]
        else:
            cam = Camera.parse(line)
            root = work / f"{scene}-{name}"
            if not (root / ".complete").is_file():
                log(f"cameras: rendering the {scene} test trajectory through {cam.to_string()}")
                render_dataset(root, n_sequences=n_seq, frames_per_sequence=frames, seed=seed, scene=scene,
                               camera=cam, splits=("test",), n_jobs=n_jobs, depth=False)
                (root / ".complete").write_text("rendered\n")
            qs = load_7scenes(root).split("test")
            if not np.allclose(qs.poses, test.poses, atol=1e-6):
                raise ValueError(f"{root}: the re-rendered test poses are not the dataset's")
            images, camera, truth = [qs.image_paths[i] for i in q], cam.to_string(), qs.poses[q]
        log(f"cameras: {scene} / {name}: {len(images)} queries")
        res = _localize(model, images, camera)
        rows.append(_summary(scene, name, line, res, truth))
    native_share = rows[0]["within_5cm_5deg"]
    for r in rows:
        r["ratio_to_native"] = r["within_5cm_5deg"] / native_share if native_share > 0 else float("nan")
    return rows, model


@register("cameras", "Queries from other cameras",
          "a model of the mapping camera queried through another size, fx != fy and radial distortion")
def cameras(ctx, out) -> Section:
    """Queries from other cameras: share within 5 cm / 5 deg against the native one."""
    out = Path(out)
    try:
        built_in_scene(ctx.dataset)
    except ValueError as e:
        sec = Section("Queries from other cameras")
        sec.text(f"Not run: {e}.")
        sec.data.update(rows=[], notes=[str(e)])
        return sec
    work = (ctx.cache_dir or out) / "cameras"
    rows, model = camera_rows(ctx.dataset, work / ctx.dataset.name, step=4 if ctx.quick else 1, n_jobs=ctx.n_jobs,
                              log=ctx.log)
    sec = Section("Queries from other cameras")
    sec.text(f"A model trained on the mapping camera of {ctx.dataset.name} (`sasse train --landmarks depth --r 20`, "
             f"{Path(model).stat().st_size:,} bytes on disk) queried with the test trajectory rendered through "
             "other cameras.  'wrong refined': frames reported refined but more than "
             f"{100 * WRONG_M:.0f} cm or {WRONG_DEG:g} deg off, as a share of the refined frames.  Query path: "
             f"{rows[0]['query_path']}.")
    cols = [("camera", "camera", "{}"), ("camera_string", "COLMAP camera", "`{}`"), ("frames", "frames", "{}"),
            ("within_5cm_5deg", "within 5 cm / 5 deg", "{:.1%}"), ("ratio_to_native", "x native", "{:.3f}"),
            ("median_cm", "median cm", "{:.2f}"), ("median_deg", "median deg", "{:.3f}"),
            ("refined", "refined", "{:.1%}"), ("refined_wrong_share", "wrong refined", "{:.2%}"),
            ("prior_median_cm", "SASSE median cm", "{:.1f}"), ("median_ms", "ms / query", "{:.0f}")]
    sec.table(rows, cols)
    path = out / "cameras.csv"
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    sec.csv(path)
    (out / "cameras.json").write_text(json.dumps({"dataset": str(ctx.dataset.root), "model": str(model),
                                                  "model_bytes": Path(model).stat().st_size, "rows": rows},
                                                 indent=1))
    sec.files.append(out / "cameras.json")
    sec.data.update(rows=rows)
    return sec
