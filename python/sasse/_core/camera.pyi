"""
Camera models (COLMAP's ids, names and parameters): validation, projection, undistortion
"""
from __future__ import annotations
import numpy
import numpy.typing
import typing
__all__: list[str] = ['Camera', 'CameraError', 'MAX_FOCAL_RATIO', 'MAX_SIDE', 'MIN_FOCAL_RATIO', 'camera_model', 'models', 'unsupported_models']
class CameraError(ValueError):
    pass
class Camera:
    """
    A validated camera: model (COLMAP's name and parameter order), width, height.
    """
    __hash__: typing.ClassVar[None] = None
    @staticmethod
    def from_model_id(model_id: typing.SupportsInt | typing.SupportsIndex, width: typing.Any, height: typing.Any, params: typing.Any) -> Camera:
        """
        Camera of COLMAP's model id (cameras.bin).
        """
    @staticmethod
    def parse(line: str) -> Camera:
        """
        Camera of one line 'MODEL WIDTH HEIGHT PARAMS...' (hloc query lists, cameras.txt after CAMERA_ID).
        """
    def __eq__(self, arg0: Camera) -> bool:
        ...
    def __getstate__(self) -> str:
        ...
    def __init__(self, model: str, width: typing.Any, height: typing.Any, params: typing.Any) -> None:
        """
        Camera of a model name and COLMAP's parameter list; CameraError (a ValueError, .field) naming what is wrong.
        """
    def __repr__(self) -> str:
        ...
    def __setstate__(self, arg0: str) -> None:
        ...
    def __str__(self) -> str:
        ...
    def normalized_of_pixels(self, pixels: typing.Any) -> numpy.typing.NDArray[numpy.float64]:
        """
        Undistorted normalized coordinates (n, 2) of pixels (n, 2), as cv2.undistortPoints; NaN rows where the inverse does not converge.
        """
    def pixels_of_normalized(self, normalized: typing.Any) -> numpy.typing.NDArray[numpy.float64]:
        """
        Pixels (n, 2) of undistorted normalized coordinates (X/Z, Y/Z).
        """
    def project(self, points: typing.Any) -> numpy.typing.NDArray[numpy.float64]:
        """
        Pixels (n, 2) of camera-frame points (n, 3); NaN rows where Z <= 0.
        """
    def to_string(self) -> str:
        """
        'MODEL WIDTH HEIGHT PARAMS...' (parse gives it back).
        """
    def undistort(self, pixels: typing.Any) -> numpy.typing.NDArray[numpy.float64]:
        """
        Pixels (n, 2) of the same camera without distortion, as cv2.undistortPoints(..., P=K).
        """
    @property
    def K(self) -> typing.Annotated[numpy.typing.NDArray[numpy.float64], "[3, 3]"]:
        """
        [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
        """
    @property
    def cx(self) -> float:
        ...
    @property
    def cy(self) -> float:
        ...
    @property
    def fx(self) -> float:
        ...
    @property
    def fy(self) -> float:
        ...
    @property
    def has_distortion(self) -> bool:
        ...
    @property
    def height(self) -> int:
        ...
    @property
    def model(self) -> str:
        ...
    @property
    def model_id(self) -> int:
        ...
    @property
    def params(self) -> list[float]:
        ...
    @property
    def width(self) -> int:
        ...
def camera_model(model: typing.Any) -> dict:
    """
    The table row of a model name or COLMAP id; CameraError naming the model and the supported ones.
    """
def models() -> list:
    """
    The supported models in id order: dicts of id (COLMAP's), name, num_params, params_info.
    """
def unsupported_models() -> dict:
    """
    COLMAP's other models, id -> name: known, refused by name.
    """
MAX_FOCAL_RATIO: float = 1000.0
MAX_SIDE: int = 2147483647
MIN_FOCAL_RATIO: float = 0.001
