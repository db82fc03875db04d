"""
sasse C++ core: bit decoders, model inference, VLAD aggregation, pose-graph refinement, absolute pose, landmark maps
"""
from __future__ import annotations
import collections.abc
import numpy
import numpy.typing
import typing
from . import pgo
from . import pose
from . import landmarks
from . import camera
__all__: list[str] = ['FORMAT_VERSION', 'FormatError', 'LocalizationResult', 'Localizer', 'LocalizerOptions', 'MAX_DIM', 'MAX_META_DEPTH', 'MAX_MODEL_BYTES', 'MAX_PARTS', 'Model', 'Part', 'Tracker', 'TrackerOptions', 'VladEncoder', 'VladOptions', 'best_word_in_interval', 'best_word_in_range', 'bits_to_double', 'bits_to_float', 'camera', 'classify_half', 'crc32', 'decode_gray_word', 'decode_ieee_word', 'decode_rotation', 'decode_thermometer', 'descriptor_section', 'encodings', 'float_to_half', 'gray_to_binary', 'half_to_float', 'ieee_word_range', 'landmark_pool_section', 'landmark_sections', 'landmarks', 'list_sections', 'local_features', 'nearest_rotation', 'pgo', 'pose', 'rotations', 'section_table', 'stat_section', 'validate_sections', 'vlad_aggregate', 'without_sections', 'word_score']
class FormatError(ValueError):
    pass
class Part:
    """
    One part (cluster): scores = Z^T (W^T x + c) + mu.
    """
    def __init__(self, W: typing.Annotated[numpy.typing.ArrayLike, numpy.float32, "[m, n]"], c: typing.Annotated[numpy.typing.ArrayLike, numpy.float32, "[m, 1]"], Z: typing.Annotated[numpy.typing.ArrayLike, numpy.float32, "[m, n]"], mu: typing.Annotated[numpy.typing.ArrayLike, numpy.float32, "[m, 1]"], lo: typing.Annotated[numpy.typing.ArrayLike, numpy.float64, "[m, 1]"], hi: typing.Annotated[numpy.typing.ArrayLike, numpy.float64, "[m, 1]"], center: typing.Annotated[numpy.typing.ArrayLike, numpy.float64, "[m, 1]"]) -> None:
        ...
    @property
    def W(self) -> typing.Annotated[numpy.typing.NDArray[numpy.float32], "[m, n]"]:
        ...
    @property
    def Z(self) -> typing.Annotated[numpy.typing.NDArray[numpy.float32], "[m, n]"]:
        ...
    @property
    def c(self) -> typing.Annotated[numpy.typing.NDArray[numpy.float32], "[m, 1]"]:
        ...
    @property
    def center(self) -> typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 1]"]:
        ...
    @property
    def hi(self) -> typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 1]"]:
        ...
    @property
    def lo(self) -> typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 1]"]:
        ...
    @property
    def mu(self) -> typing.Annotated[numpy.typing.NDArray[numpy.float32], "[m, 1]"]:
        ...
class Model:
    """
    A SASSE model ready for inference (thread-safe).
    """
    @staticmethod
    def from_bytes(data: bytes, source: str = '<bytes>') -> Model:
        ...
    @staticmethod
    def load(path: typing.Any) -> Model:
        """
        Load a .sasse model file (str, bytes or os.PathLike path); raises FormatError (a ValueError) for content, OSError (FileNotFoundError, PermissionError, ...) for a path that cannot be opened.
        """
    def __copy__(self) -> Model:
        """
        A copy (the C++ copy constructor): the same weights, metadata and sections.
        """
    def __deepcopy__(self, memo: dict) -> Model:
        ...
    def __init__(self, encoding: str, bits: typing.SupportsInt | typing.SupportsIndex, dim: typing.SupportsInt | typing.SupportsIndex, storage: str, router: typing.Annotated[numpy.typing.ArrayLike, numpy.float32, "[m, n]"], parts: collections.abc.Sequence[Part], decoder: str = 'sign', rotation: str = 'quaternion') -> None:
        ...
    def confidence(self, scores: typing.Annotated[numpy.typing.NDArray[numpy.float32], "[m, 1]"], part: typing.SupportsInt | typing.SupportsIndex, router_margin: typing.SupportsFloat | typing.SupportsIndex = ...) -> float:
        """
        Confidence of one score row (L,) of a part, given the router margin.
        """
    def decision_batch(self, X: typing.Annotated[numpy.typing.NDArray[numpy.float32], "[m, n]", "flags.c_contiguous"]) -> tuple[typing.Annotated[numpy.typing.NDArray[numpy.int32], "[m, 1]"], typing.Annotated[numpy.typing.NDArray[numpy.float32], "[m, n]"]]:
        """
        (parts (n,), scores (n, L)) for every row of X.
        """
    def decode_scores(self, scores: typing.Annotated[numpy.typing.NDArray[numpy.float32], "[m, 1]"], part: typing.SupportsInt | typing.SupportsIndex) -> typing.Annotated[numpy.typing.NDArray[numpy.float64], "[7, 1]"]:
        ...
    def predict(self, x: numpy.ndarray, num_threads: typing.SupportsInt | typing.SupportsIndex = 0, out: typing.Any = None) -> numpy.ndarray:
        """
        Pose [qw qx qy qz tx ty tz] (7,) of one descriptor x (d,), or poses (n, 7) of the
        rows of x (n, d); float32 (other dtypes are converted).  num_threads: batch threads,
        <= 0 for the CPUs this process may use (one thread for small batches).  out: a
        writable C-contiguous float64 array of the result's shape, (7,) or (n, 7), written
        and returned (no allocation per call).
        """
    def predict_batch(self, X: typing.Annotated[numpy.typing.NDArray[numpy.float32], "[m, n]", "flags.c_contiguous"], num_threads: typing.SupportsInt | typing.SupportsIndex = 0) -> typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 7]"]:
        """
        Poses (n, 7) of the rows of X (n, d), float32, C-contiguous.
        """
    def predict_batch_with_confidence(self, X: typing.Annotated[numpy.typing.NDArray[numpy.float32], "[m, n]", "flags.c_contiguous"], num_threads: typing.SupportsInt | typing.SupportsIndex = 0) -> tuple[typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 7]"], typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 1]"]]:
        """
        (poses (n, 7), confidences (n,)) of the rows of X (n, d), float32, C-contiguous.
        """
    def predict_with_confidence(self, x: typing.Annotated[numpy.typing.NDArray[numpy.float32], "[m, 1]"]) -> tuple[typing.Annotated[numpy.typing.NDArray[numpy.float64], "[7, 1]"], float]:
        """
        (pose (7,), confidence in (0, 1]) of one descriptor x (d,).
        """
    def rank(self, part: typing.SupportsInt | typing.SupportsIndex) -> int:
        """
        r of a part.
        """
    def route(self, x: typing.Annotated[numpy.typing.NDArray[numpy.float32], "[m, 1]"]) -> int:
        ...
    def scores(self, x: typing.Annotated[numpy.typing.NDArray[numpy.float32], "[m, 1]"], part: typing.SupportsInt | typing.SupportsIndex) -> typing.Annotated[numpy.typing.NDArray[numpy.float32], "[m, 1]"]:
        ...
    def storage_bytes(self, as_float64: bool = False) -> dict:
        ...
    @property
    def bits(self) -> int:
        ...
    @property
    def decoder(self) -> str:
        ...
    @property
    def descriptor_kind(self) -> str:
        ...
    @property
    def dim(self) -> int:
        ...
    @property
    def encoding(self) -> str:
        ...
    @property
    def extra_sections(self) -> dict:
        ...
    @property
    def kernel(self) -> str:
        ...
    @property
    def label_dim(self) -> int:
        ...
    @property
    def metadata(self) -> typing.Any:
        ...
    @property
    def metadata_json(self) -> str:
        ...
    @property
    def num_components(self) -> int:
        ...
    @property
    def num_parts(self) -> int:
        ...
    @property
    def parts(self) -> list[Part]:
        ...
    @property
    def rotation(self) -> str:
        ...
    @property
    def router(self) -> typing.Annotated[numpy.typing.NDArray[numpy.float32], "[m, n]"]:
        ...
    @property
    def storage(self) -> str:
        ...
class VladOptions:
    """
    VLAD post-processing steps (in this order).
    """
    def __init__(self, intra_norm: bool = True, power_norm: bool = True, l2_norm: bool = True) -> None:
        ...
    @property
    def intra_norm(self) -> bool:
        ...
    @property
    def l2_norm(self) -> bool:
        ...
    @property
    def power_norm(self) -> bool:
        ...
class VladEncoder:
    """
    A VLAD codebook with its options (thread-safe).
    """
    @staticmethod
    def from_model(model: Model) -> VladEncoder:
        ...
    @staticmethod
    def from_section(body: bytes) -> VladEncoder:
        ...
    def __init__(self, codebook: typing.Annotated[numpy.typing.ArrayLike, numpy.float32, "[m, n]"], intra_norm: bool = True, power_norm: bool = True, l2_norm: bool = True, local: typing.SupportsInt | typing.SupportsIndex = 0, max_features: typing.SupportsInt | typing.SupportsIndex = 0, orb_levels: typing.SupportsInt | typing.SupportsIndex = 8) -> None:
        ...
    def encode(self, X: typing.Annotated[numpy.typing.NDArray[numpy.float32], "[m, n]", "flags.c_contiguous"]) -> typing.Annotated[numpy.typing.NDArray[numpy.float32], "[m, 1]"]:
        """
        VLAD (K*D,) of local descriptors X (n, D), float32 C-contiguous.
        """
    def to_section(self) -> bytes:
        ...
    @property
    def codebook(self) -> typing.Annotated[numpy.typing.NDArray[numpy.float32], "[m, n]"]:
        ...
    @property
    def dim(self) -> int:
        ...
    @property
    def intra_norm(self) -> bool:
        ...
    @property
    def l2_norm(self) -> bool:
        ...
    @property
    def local(self) -> int:
        ...
    @property
    def local_dim(self) -> int:
        ...
    @property
    def max_features(self) -> int:
        ...
    @property
    def num_clusters(self) -> int:
        ...
    @property
    def orb_levels(self) -> int:
        ...
    @property
    def power_norm(self) -> bool:
        ...
class LocalizerOptions:
    """
    What a query does (sasse/localizer.hpp).
    """
    __hash__: typing.ClassVar[None] = None
    def __copy__(self) -> LocalizerOptions:
        ...
    def __deepcopy__(self, memo: dict) -> LocalizerOptions:
        ...
    def __eq__(self, arg0: typing.Any) -> bool:
        ...
    def __getstate__(self) -> dict:
        ...
    @typing.overload
    def __init__(self) -> None:
        """
        Defaults of the C++ struct.
        """
    @typing.overload
    def __init__(self, **kwargs) -> None:
        """
        Defaults of the C++ struct, with the given fields replaced (unknown names: TypeError).
        """
    def __repr__(self) -> str:
        ...
    def __setstate__(self, arg0: dict) -> None:
        ...
    def todict(self) -> dict:
        """
        The fields as a dict (nested options as dicts).
        """
    @property
    def landmarks(self) -> landmarks.LandmarkQueryOptions:
        """
        LandmarkQueryOptions; image_width / image_height 0: the mapping camera's size
        """
    @landmarks.setter
    def landmarks(self, arg0: landmarks.LandmarkQueryOptions) -> None:
        ...
    @property
    def refine(self) -> bool:
        """
        refine with the landmark map when the file has one
        """
    @refine.setter
    def refine(self, arg0: bool) -> None:
        ...
class LocalizationResult:
    """
    One query's answer; poses (7,) [qw qx qy qz tx ty tz] camera-to-world.
    """
    __hash__: typing.ClassVar[None] = None
    def __copy__(self) -> LocalizationResult:
        ...
    def __deepcopy__(self, memo: dict) -> LocalizationResult:
        ...
    def __eq__(self, arg0: typing.Any) -> bool:
        ...
    def __getstate__(self) -> dict:
        ...
    @typing.overload
    def __init__(self) -> None:
        """
        Defaults of the C++ struct.
        """
    @typing.overload
    def __init__(self, **kwargs) -> None:
        """
        Defaults of the C++ struct, with the given fields replaced (unknown names: TypeError).
        """
    def __repr__(self) -> str:
        ...
    def __setstate__(self, arg0: dict) -> None:
        ...
    def todict(self) -> dict:
        """
        The fields as a dict (nested options as dicts).
        """
    @property
    def confidence(self) -> float:
        """
        the refinement's confidence; 0 when not refined
        """
    @confidence.setter
    def confidence(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def inlier_ratio(self) -> float:
        """
        num_inliers / num_matches
        """
    @inlier_ratio.setter
    def inlier_ratio(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def num_candidates(self) -> int:
        """
        landmarks searched
        """
    @num_candidates.setter
    def num_candidates(self, arg0: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
    @property
    def num_inliers(self) -> int:
        """
        RANSAC inliers
        """
    @num_inliers.setter
    def num_inliers(self, arg0: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
    @property
    def num_matches(self) -> int:
        """
        matches passing the ratio test
        """
    @num_matches.setter
    def num_matches(self, arg0: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
    @property
    def pose(self) -> typing.Annotated[numpy.typing.NDArray[numpy.float64], "[7, 1]"]:
        """
        (7,) refined pose, or the prior when not refined
        """
    @pose.setter
    def pose(self, arg0: typing.Annotated[numpy.typing.ArrayLike, numpy.float64, "[7, 1]"]) -> None:
        ...
    @property
    def prior(self) -> typing.Annotated[numpy.typing.NDArray[numpy.float64], "[7, 1]"]:
        """
        (7,) SASSE's pose
        """
    @prior.setter
    def prior(self, arg0: typing.Annotated[numpy.typing.ArrayLike, numpy.float64, "[7, 1]"]) -> None:
        ...
    @property
    def prior_confidence(self) -> float:
        """
        SASSE's confidence in (0, 1]
        """
    @prior_confidence.setter
    def prior_confidence(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def refined(self) -> bool:
        """
        False: no map, refine off, or too few inliers
        """
    @refined.setter
    def refined(self, arg0: bool) -> None:
        ...
    @property
    def retried_all(self) -> bool:
        """
        the prior-restricted match fell back and all landmarks were tried
        """
    @retried_all.setter
    def retried_all(self, arg0: bool) -> None:
        ...
    @property
    def seconds_descriptor(self) -> float:
        """
        global descriptor
        """
    @seconds_descriptor.setter
    def seconds_descriptor(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def seconds_features(self) -> float:
        """
        local features: extraction and the keypoints' camera mapping
        """
    @seconds_features.setter
    def seconds_features(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def seconds_matching(self) -> float:
        """
        landmark matching
        """
    @seconds_matching.setter
    def seconds_matching(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def seconds_prior(self) -> float:
        """
        SASSE prior
        """
    @seconds_prior.setter
    def seconds_prior(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def seconds_ransac(self) -> float:
        """
        RANSAC and refinement
        """
    @seconds_ransac.setter
    def seconds_ransac(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def seconds_total(self) -> float:
        """
        sum of the stages
        """
    @property
    def tracked(self) -> bool:
        """
        Tracker.track: the prior was the previous frame's refined pose (no SASSE prior)
        """
    @tracked.setter
    def tracked(self, arg0: bool) -> None:
        ...
class Localizer:
    """
    A model file ready to localize (sasse::Localizer): local features -> global descriptor -> SASSE prior -> landmark refinement.
    """
    @staticmethod
    def from_parts(model: Model, vlad: VladEncoder | None, landmarks: typing.Any) -> Localizer:
        """
        From the parts: a Model, a VladEncoder or None, and None or a landmark dict as
        landmarks.from_model gives it (map, K, width, height, feature_kind, max_features and
        optionally camera, the whole mapping camera).
        """
    @staticmethod
    def load(path: typing.Any) -> Localizer:
        """
        Load a model file; FormatError / OSError as Model.load.
        """
    def __init__(self, model: Model) -> None:
        """
        From a loaded Model (its VLAD section and landmark map, if any).
        """
    def localize(self, keypoints: typing.Any, descriptors: typing.Any, *, camera: typing.Any = None, options: typing.Any = None, x: typing.Any = None) -> LocalizationResult:
        """
        The whole query: keypoints (n, 2) pixels of `camera` (None: the mapping camera) and
        descriptors (n, D).  Without x, the VLAD of the descriptors is the global descriptor;
        with x (d,), that one is (a Fisher vector, or a VLAD of other local features), and
        the features are the map's.  Returns a LocalizationResult.
        """
    def localize_descriptor(self, x: typing.Any) -> LocalizationResult:
        """
        SASSE's prior alone of a global descriptor x (d,): a LocalizationResult, refined False.
        """
    def localize_from_prior(self, prior: typing.Any, keypoints: typing.Any, descriptors: typing.Any, *, camera: typing.Any = None, options: typing.Any = None) -> LocalizationResult:
        """
        The refinement alone from a given prior (7,), e.g. the previous frame's pose: no
        global descriptor or SASSE prior is computed.  A LocalizationResult.
        """
    def to_mapping_pixels(self, keypoints: typing.Any, camera: camera.Camera) -> tuple[typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 2]"], numpy.typing.NDArray[numpy.int64]]:
        """
        (pixels (m, 2) of the mapping camera, rows (m,) kept) of keypoints (n, 2) of `camera`:
        undistorted, re-projected with the map's K; rows that do not undistort are dropped.
        """
    @property
    def has_landmarks(self) -> bool:
        ...
    @property
    def has_vlad(self) -> bool:
        ...
    @property
    def mapping_camera(self) -> camera.Camera | None:
        """
        The landmark map's camera (the file's whole CAMK camera), or None without a map.
        """
    @property
    def model(self) -> Model:
        ...
class TrackerOptions:
    """
    How a sequence is tracked (sasse/tracker.hpp).
    """
    __hash__: typing.ClassVar[None] = None
    def __copy__(self) -> TrackerOptions:
        ...
    def __deepcopy__(self, memo: dict) -> TrackerOptions:
        ...
    def __eq__(self, arg0: typing.Any) -> bool:
        ...
    def __getstate__(self) -> dict:
        ...
    @typing.overload
    def __init__(self) -> None:
        """
        Defaults of the C++ struct.
        """
    @typing.overload
    def __init__(self, **kwargs) -> None:
        """
        Defaults of the C++ struct, with the given fields replaced (unknown names: TypeError).
        """
    def __repr__(self) -> str:
        ...
    def __setstate__(self, arg0: dict) -> None:
        ...
    def todict(self) -> dict:
        """
        The fields as a dict (nested options as dicts).
        """
    @property
    def localizer(self) -> LocalizerOptions:
        """
        LocalizerOptions of the global relocalization (and the matcher of tracked frames)
        """
    @localizer.setter
    def localizer(self, arg0: LocalizerOptions) -> None:
        ...
    @property
    def max_step_deg(self) -> float:
        """
        a larger rotation from the previous pose: lost
        """
    @max_step_deg.setter
    def max_step_deg(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def max_step_m(self) -> float:
        """
        a larger move from the previous pose: lost
        """
    @max_step_m.setter
    def max_step_m(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def min_inliers(self) -> int:
        """
        fewer inliers while tracking: lost, relocalize
        """
    @min_inliers.setter
    def min_inliers(self, arg0: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
    @property
    def visibility_margin(self) -> float:
        """
        image border margin of a tracked frame's candidates (fraction of width / height)
        """
    @visibility_margin.setter
    def visibility_margin(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
class Tracker:
    """
    Tracks one sequence (sasse::Tracker): the previous refined pose is the next
    frame's prior; a frame that does not track is relocalized globally.
    """
    def __init__(self, localizer: Localizer, options: typing.Any = None) -> None:
        """
        ValueError naming the field for bad options, or when the model has no landmark map.
        """
    def reset(self) -> None:
        """
        Forget the previous pose: the next frame is relocalized.
        """
    def track(self, keypoints: typing.Any, descriptors: typing.Any, *, camera: typing.Any = None, x: typing.Any = None) -> LocalizationResult:
        """
        The next frame's LocalizationResult (tracked True when the previous pose was its prior).
        """
    @property
    def last_pose(self) -> typing.Annotated[numpy.typing.NDArray[numpy.float64], "[7, 1]"]:
        ...
    @property
    def options(self) -> TrackerOptions:
        ...
    @property
    def tracking(self) -> bool:
        ...
def _batch_threads(n: typing.SupportsInt | typing.SupportsIndex, num_threads: typing.SupportsInt | typing.SupportsIndex = 0) -> int:
    """
    Threads predict_batch uses for n rows.
    """
def _kernel_dot(A: typing.Annotated[numpy.typing.ArrayLike, numpy.float32], x: typing.Annotated[numpy.typing.ArrayLike, numpy.float32], bias: typing.Annotated[numpy.typing.ArrayLike, numpy.float32], kernel: str) -> numpy.typing.NDArray[numpy.float32]:
    """
    A @ x + bias (the router's dot products) through one kernel set, for tests.
    """
def _kernel_gemm(B: typing.Annotated[numpy.typing.ArrayLike, numpy.float32], X: typing.Annotated[numpy.typing.ArrayLike, numpy.float32], bias: typing.Annotated[numpy.typing.ArrayLike, numpy.float32], kernel: str) -> numpy.typing.NDArray[numpy.float32]:
    """
    X @ B + bias through one kernel set ('portable' or 'avx2'), for tests.
    """
def _kernel_half_to_float(bits: typing.Annotated[numpy.typing.ArrayLike, numpy.uint16], kernel: str) -> numpy.typing.NDArray[numpy.float32]:
    ...
def _kernel_names() -> list:
    ...
def _set_min_rows_per_thread(rows: typing.SupportsInt | typing.SupportsIndex) -> int:
    """
    Benchmarks only: rows per batch thread (default _MIN_ROWS_PER_THREAD); returns the old value.
    """
def _usable_cpus() -> int:
    """
    CPUs this process may use (affinity mask, cgroup CPU quota): the batch pool's size.
    """
def _vlad_accumulate(kernel: str, X: typing.Annotated[numpy.typing.NDArray[numpy.float32], "[m, n]", "flags.c_contiguous"], codebook: typing.Annotated[numpy.typing.NDArray[numpy.float32], "[m, n]", "flags.c_contiguous"]) -> typing.Annotated[numpy.typing.NDArray[numpy.float32], "[m, n]"]:
    """
    Unnormalized residual sums (K, D) through one kernel, for tests.
    """
def _vlad_kernels() -> list:
    ...
def best_word_in_interval(scores: typing.Annotated[numpy.typing.ArrayLike, numpy.float32], bits: typing.SupportsInt | typing.SupportsIndex, first: typing.SupportsInt | typing.SupportsIndex, last: typing.SupportsInt | typing.SupportsIndex) -> tuple[int, float]:
    """
    (word, score): the word of highest bit score in [first, last], ties to the smallest.
    """
def best_word_in_range(scores: typing.Annotated[numpy.typing.ArrayLike, numpy.float32], lo: typing.SupportsFloat | typing.SupportsIndex, hi: typing.SupportsFloat | typing.SupportsIndex, bits: typing.SupportsInt | typing.SupportsIndex) -> int:
    """
    The range decoder's word for one ieee component with training range [lo, hi].
    """
def bits_to_double(bits: typing.Annotated[numpy.typing.ArrayLike, numpy.uint64]) -> numpy.typing.NDArray[numpy.float64]:
    ...
def bits_to_float(bits: typing.Annotated[numpy.typing.ArrayLike, numpy.uint32]) -> numpy.typing.NDArray[numpy.float32]:
    ...
def classify_half(bits: typing.Annotated[numpy.typing.ArrayLike, numpy.uint16]) -> numpy.typing.NDArray[numpy.uint8]:
    """
    0 zero, 1 subnormal, 2 normal, 3 infinite, 4 nan.
    """
def crc32(data: typing.Any, value: typing.SupportsInt | typing.SupportsIndex = 0) -> int:
    """
    CRC-32 as zlib.crc32(data, value) of a bytes-like object (used by the model file).
    """
def decode_gray_word(word: typing.SupportsInt | typing.SupportsIndex, bits: typing.SupportsInt | typing.SupportsIndex, lo: typing.SupportsFloat | typing.SupportsIndex, hi: typing.SupportsFloat | typing.SupportsIndex) -> float:
    ...
def decode_ieee_word(word: typing.SupportsInt | typing.SupportsIndex, bits: typing.SupportsInt | typing.SupportsIndex) -> float:
    ...
def decode_rotation(rotation: str, r: typing.Annotated[numpy.typing.ArrayLike, numpy.float64], fallback: typing.Annotated[numpy.typing.ArrayLike, numpy.float64]) -> numpy.typing.NDArray[numpy.float64]:
    """
    Unit quaternions (n, 4), qw >= 0, of rotation values r (n, components) as the model decodes them (renormalized, or projected onto SO(3)); fallback where r is degenerate.
    """
def decode_thermometer(scores: typing.Annotated[numpy.typing.ArrayLike, numpy.float32], bits: typing.SupportsInt | typing.SupportsIndex, lo: typing.SupportsFloat | typing.SupportsIndex, hi: typing.SupportsFloat | typing.SupportsIndex) -> float:
    """
    lo + (hi - lo) * (number of scores > 0) / bits.
    """
def descriptor_section(model: typing.Any) -> typing.Any:
    """
    The model's descriptor sections (VLAD or FISH, and LOCF) parsed in C++: None without one, else
    a dict kind, K, D, options, local, max_features, orb_levels, octaves (None: default), downscale
    and codebook (K, D) or weights (K,), means, variances (K, D), float32.
    """
def encodings() -> list:
    """
    The encoding table (sasse/encoding.hpp), one dict per row in code order: name, code (the file's encoding byte), valid_bits, bits_rule, label_width (labels per component for each valid b), words (decodes b-bit words), range_decoder (range differs from sign).
    """
def float_to_half(values: typing.Annotated[numpy.typing.ArrayLike, numpy.float32]) -> numpy.typing.NDArray[numpy.uint16]:
    """
    float32 -> binary16 bit patterns, round to nearest even.
    """
def gray_to_binary(gray: typing.Annotated[numpy.typing.ArrayLike, numpy.uint64]) -> numpy.typing.NDArray[numpy.uint64]:
    ...
def half_to_float(bits: typing.Annotated[numpy.typing.ArrayLike, numpy.uint16]) -> numpy.typing.NDArray[numpy.float32]:
    """
    binary16 bit patterns (uint16) -> float32, elementwise.
    """
def ieee_word_range(lo: typing.SupportsFloat | typing.SupportsIndex, hi: typing.SupportsFloat | typing.SupportsIndex, bits: typing.SupportsInt | typing.SupportsIndex) -> list[tuple[int, int]]:
    """
    Word intervals [(first, last), ...] (1 or 2) of the b-bit IEEE words with a value in [lo, hi] rounded outward.
    """
def landmark_pool_section(model: typing.Any) -> typing.Any:
    """
    The model's LMPL section (the landmark pool kept for updates) parsed in C++: None without one,
    else a dict header (the JSON header as Python objects) and arrays {name: ndarray (copied):
    positions (n, 3) <f8, descriptors (n, dim) <f2, counts (n,) <u4, frame_offsets (n + 1,) <u4,
    frames <u4}.
    """
def landmark_sections(model: typing.Any) -> typing.Any:
    """
    The model's landmark-map sections (CAMK, LMPQ, LMKS) parsed in C++: None without LMKS, else a
    dict width, height, fx, fy, cx, cy (the pinhole part), camera (the whole camera, 'MODEL W H
    PARAMS...'), camera_version (CAMK's layout, 1 or 2), codebook (m, ks, dsub) float16 (None: binary
    bits), version, feature (a kind
    code), max_features, centre (3,), positions16 (n, 3) float16, codes (n, m) uint8.
    """
def list_sections(data: bytes, source: typing.Any = '<memory>') -> list:
    """
    (tag, flags, offset of the section header, body length) of every section of a model file's
    bytes, in file order, after the file is validated as Model.from_bytes does.
    """
def local_features(model: typing.Any = None) -> list:
    """
    The local-feature kind table (sasse/local_features.hpp): one dict (code, name, dim, binary,
    contrast_threshold, user, contrast, default_octaves, octave_range) per row; with a model, its 'LKND' rows too.
    """
def nearest_rotation(M: typing.Annotated[numpy.typing.ArrayLike, numpy.float64]) -> numpy.typing.NDArray[numpy.float64]:
    """
    The rotations (n, 3, 3) nearest (Frobenius) to M, det +1 (3x3 JacobiSVD).
    """
def rotations() -> list:
    """
    The rotation table (sasse/encoding.hpp, kRotations), one dict per row in code order: name, code (the file's rotation byte), components (rotation values per pose; a pose has 3 more).
    """
def section_table() -> list:
    """
    The model file's section table: one dict (tag, version, required, what) per known section.
    """
def stat_section(model: typing.Any) -> typing.Any:
    """
    The model's STAT section parsed in C++: None without one, else a dict header (the JSON header
    as Python objects) and arrays {name: ndarray (copied, little-endian dtype as stored)}.
    """
def validate_sections(sections: dict, dim: typing.SupportsInt | typing.SupportsIndex = 0, parts: typing.SupportsInt | typing.SupportsIndex = 0, descriptor: typing.SupportsInt | typing.SupportsIndex = 0, source: typing.Any = '<sections>') -> None:
    """
    Validate optional sections {tag: body} as the reader does at load (offsets within each
    body); dim = 0 skips the checks against a model.  Raises sasse.FormatError.
    """
def vlad_aggregate(X: typing.Annotated[numpy.typing.NDArray[numpy.float32], "[m, n]", "flags.c_contiguous"], codebook: typing.Annotated[numpy.typing.NDArray[numpy.float32], "[m, n]", "flags.c_contiguous"], intra_norm: bool = True, power_norm: bool = True, l2_norm: bool = True) -> typing.Annotated[numpy.typing.NDArray[numpy.float32], "[m, 1]"]:
    """
    VLAD (K*D,) of local descriptors X (n, D) against codebook (K, D), float32 C-contiguous.
    """
def without_sections(data: bytes, tags: collections.abc.Sequence[str], source: typing.Any = '<memory>') -> bytes:
    """
    The model file's bytes without the optional sections of these tags (every other byte kept,
    header counts and CRCs rewritten).  The input is validated as a load does but for those
    sections, which are only framed (a damaged body is removed all the same); the result is
    loaded whole before it is returned.  Raises sasse.FormatError.
    """
def word_score(scores: typing.Annotated[numpy.typing.ArrayLike, numpy.float32], bits: typing.SupportsInt | typing.SupportsIndex, word: typing.SupportsInt | typing.SupportsIndex) -> float:
    ...
FORMAT_VERSION: tuple = (1, 2)
MAX_DIM: int = 1048576
MAX_META_DEPTH: int = 64
MAX_MODEL_BYTES: int = 1073741824
MAX_PARTS: int = 65536
_MIN_ROWS_PER_THREAD: int = 64
__version__: str = '0.2.0'
