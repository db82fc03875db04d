"""Cameras of the dataset loaders: the C++ camera table (``sasse._core.camera``) read
from a loader's fields, its errors made DatasetErrors that name the file and line or
byte, and the intrinsics dict of a Dataset.

A dataset's ``intrinsics`` (and ``info["intrinsics_by_image"]``) is a plain dict,
``model width height params fx fy cx cy`` (7-Scenes-layout folders give only the last
six: a pinhole camera); :func:`camera_of` turns either kind back into a validated
``Camera``.
"""
from __future__ import annotations

from sasse.datasets.base import DatasetError

__all__ = ["make_camera", "parse_camera", "camera_intrinsics", "camera_of", "model_row"]


def _core():
    from sasse import _core

    return _core.camera


def model_row(model, where: str) -> dict:
    """The camera table's row (id, name, num_params, params_info) of a model name or
    COLMAP id; DatasetError ``where: camera model X is not supported; supported: ...``."""
    cam = _core()
    try:
        return cam.camera_model(model)
    except cam.CameraError as e:
        raise DatasetError(f"{where}: {e}") from None


def make_camera(where: str, model, width, height, params):
    """A validated ``sasse._core.camera.Camera`` of a model name or COLMAP id; any
    problem is a DatasetError ``where: ...`` naming the field (model, count, size,
    focal length, principal point, distortion)."""
    cam = _core()
    try:
        if isinstance(model, str):
            return cam.Camera(model, int(width), int(height), [float(v) for v in params])
        return cam.Camera.from_model_id(int(model), int(width), int(height), [float(v) for v in params])
    except cam.CameraError as e:
        raise DatasetError(f"{where}: {e}") from None


def parse_camera(where: str, line: str):
    """The Camera of one line ``MODEL WIDTH HEIGHT PARAMS...`` (cameras.txt after the
    camera id, hloc's query lists after the name); DatasetError ``where: ...``."""
    cam = _core()
    try:
        return cam.Camera.parse(line)
    except cam.CameraError as e:
        raise DatasetError(f"{where}: {e}") from None


def camera_intrinsics(camera) -> dict:
    """The intrinsics dict of a Camera: ``model``, ``width``, ``height``, ``params`` and
    ``fx fy cx cy`` (the keys of the 7-Scenes intrinsics)."""
    return {"model": camera.model, "width": int(camera.width), "height": int(camera.height),
            "params": [float(v) for v in camera.params], "fx": float(camera.fx), "fy": float(camera.fy),
            "cx": float(camera.cx), "cy": float(camera.cy)}


def camera_of(intrinsics: dict, where: str = "intrinsics"):
    """The validated Camera of an intrinsics dict: its ``model`` and ``params`` when it
    has them, else the pinhole camera of ``fx fy cx cy width height``.  ValueError
    naming ``where`` for a dict without a camera model (kapture's ``UNKNOWN_CAMERA``)
    or one that the camera table refuses."""
    cam = _core()
    i = dict(intrinsics)
    model = i.get("model")
    try:
        if model is not None and model != "UNKNOWN_CAMERA":
            return cam.Camera(model, int(i["width"]), int(i["height"]), [float(v) for v in i["params"]])
        if model is None and all(k in i for k in ("fx", "fy", "cx", "cy", "width", "height")):
            return cam.Camera("PINHOLE", int(i["width"]), int(i["height"]),
                              [float(i[k]) for k in ("fx", "fy", "cx", "cy")])
    except cam.CameraError as e:
        raise ValueError(f"{where}: {e}") from None
    raise ValueError(f"{where}: no camera model with a focal length ("
                     + (f"model {model}" if model else f"keys {sorted(i)}") + "); supported models: "
                     + ", ".join(r["name"] for r in cam.models()))
