"""
Landmark map: PQ descriptors, ADC 2-NN matching, pose refinement
"""
from __future__ import annotations
import numpy
import numpy.typing
import sasse._core
import typing
__all__: list[str] = ['DEFAULT_RATIO', 'DEFAULT_SEPARATION', 'DISTINCT_NEIGHBOURS', 'LandmarkMap', 'LandmarkQueryOptions', 'LandmarkQueryResult', 'PqCodebook', 'RansacOptions', 'from_model', 'hamming_search_2nn', 'pack_bits', 'pq_search_2nn']
class PqCodebook:
    """
    Product quantizer: m sub-spaces of ks centroids over dsub dims.
    """
    def __init__(self, centroids: typing.Any) -> None:
        """
        centroids: (m, ks, dsub), ks <= 256.
        """
    def encode(self, descriptors: typing.Any) -> typing.Annotated[numpy.typing.NDArray[numpy.uint8], "[m, n]"]:
        """
        Codes (n, m) uint8 of descriptors (n, dim).
        """
    @property
    def centroids(self) -> numpy.typing.NDArray[numpy.float32]:
        ...
    @property
    def dim(self) -> int:
        ...
    @property
    def dsub(self) -> int:
        ...
    @property
    def ks(self) -> int:
        ...
    @property
    def m(self) -> int:
        ...
class RansacOptions:
    """
    LO-RANSAC absolute pose settings (sasse/absolute_pose.hpp).
    """
    __hash__: typing.ClassVar[None] = None
    def __copy__(self) -> RansacOptions:
        ...
    def __deepcopy__(self, memo: dict) -> RansacOptions:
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
        stop when P(all-inlier sample drawn) reaches this
        """
    @confidence.setter
    def confidence(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def local_optimization(self) -> bool:
        """
        LO step on each new best
        """
    @local_optimization.setter
    def local_optimization(self, arg0: bool) -> None:
        ...
    @property
    def max_iterations(self) -> int:
        """
        minimal samples drawn at most
        """
    @max_iterations.setter
    def max_iterations(self, arg0: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
    @property
    def max_reprojection_error(self) -> float:
        """
        inlier threshold (pixels)
        """
    @max_reprojection_error.setter
    def max_reprojection_error(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def min_iterations(self) -> int:
        """
        minimal samples drawn at least
        """
    @min_iterations.setter
    def min_iterations(self, arg0: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
    @property
    def ordered_sampling(self) -> bool:
        """
        PROSAC with its early exit, the rows taken best match first
        """
    @ordered_sampling.setter
    def ordered_sampling(self, arg0: bool) -> None:
        ...
    @property
    def refine_iterations(self) -> int:
        """
        LM iterations of the final refinement
        """
    @refine_iterations.setter
    def refine_iterations(self, arg0: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
    @property
    def seed(self) -> int:
        """
        sampling is deterministic for a given seed
        """
    @seed.setter
    def seed(self, arg0: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
class LandmarkQueryOptions:
    """
    Matching and RANSAC settings of a landmark query (sasse/landmarks.hpp).
    """
    __hash__: typing.ClassVar[None] = None
    def __copy__(self) -> LandmarkQueryOptions:
        ...
    def __deepcopy__(self, memo: dict) -> LandmarkQueryOptions:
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
    def image_height(self) -> int:
        """
        pixels (restrict_to_prior)
        """
    @image_height.setter
    def image_height(self, arg0: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
    @property
    def image_width(self) -> int:
        """
        pixels (restrict_to_prior)
        """
    @image_width.setter
    def image_width(self, arg0: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
    @property
    def max_depth(self) -> float:
        """
        metres; landmarks farther are skipped
        """
    @max_depth.setter
    def max_depth(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def min_inlier_ratio(self) -> float:
        """
        a smaller share of the matches as inliers: fall back to the prior
        """
    @min_inlier_ratio.setter
    def min_inlier_ratio(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def min_inliers(self) -> int:
        """
        fewer: fall back to the prior
        """
    @min_inliers.setter
    def min_inliers(self, arg0: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
    @property
    def ransac(self) -> RansacOptions:
        """
        RansacOptions
        """
    @ransac.setter
    def ransac(self, arg0: RansacOptions) -> None:
        ...
    @property
    def ratio(self) -> float:
        """
        keep a match when d1 < ratio * d2
        """
    @ratio.setter
    def ratio(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def restrict_to_prior(self) -> bool:
        """
        match only landmarks visible from the prior
        """
    @restrict_to_prior.setter
    def restrict_to_prior(self, arg0: bool) -> None:
        ...
    @property
    def retry_all(self) -> bool:
        """
        a restricted query that falls back is matched again against every landmark
        """
    @retry_all.setter
    def retry_all(self, arg0: bool) -> None:
        ...
    @property
    def separation(self) -> float:
        """
        metres: the ratio test's second neighbour is this far from the first
        """
    @separation.setter
    def separation(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def visibility_margin(self) -> float:
        """
        image border margin, fraction of width / height
        """
    @visibility_margin.setter
    def visibility_margin(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
class LandmarkQueryResult:
    """
    A landmark query's answer.
    """
    __hash__: typing.ClassVar[None] = None
    def __copy__(self) -> LandmarkQueryResult:
        ...
    def __deepcopy__(self, memo: dict) -> LandmarkQueryResult:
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
        (1 - exp(-num_inliers / 20)) * inlier_ratio; 0 when not refined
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
    def refined(self) -> bool:
        """
        False: too few inliers, the prior was kept
        """
    @refined.setter
    def refined(self, arg0: bool) -> None:
        ...
    @property
    def retried_all(self) -> bool:
        """
        the restricted query fell back and all landmarks were tried
        """
    @retried_all.setter
    def retried_all(self, arg0: bool) -> None:
        ...
    @property
    def seconds_matching(self) -> float:
        """
        seconds
        """
    @seconds_matching.setter
    def seconds_matching(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def seconds_ransac(self) -> float:
        """
        seconds
        """
    @seconds_ransac.setter
    def seconds_ransac(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
class LandmarkMap:
    """
    Landmark positions with PQ descriptor codes.
    """
    @staticmethod
    def binary(positions: typing.Any, bits: typing.Any) -> LandmarkMap:
        """
        A map of binary descriptors: positions (n, 3) world metres, bits (n, m) uint8
        packed (numpy.packbits order).  Queries give the D = 8 m bits as 0 / 1 floats and
        are matched by Hamming 2-NN.
        """
    def __init__(self, positions: typing.Any, codes: typing.Any, codebook: PqCodebook) -> None:
        """
        positions: (n, 3) world metres; codes: (n, m) uint8.
        """
    def __len__(self) -> int:
        ...
    def localize(self, keypoints: typing.Any, descriptors: typing.Any, K: typing.Any, prior: typing.Any, options: typing.Any = None) -> LandmarkQueryResult:
        """
        Refine the prior pose (7,) from keypoints (q, 2) pixels and descriptors (q, d):
        ADC 2-NN + ratio test, the second neighbour at least `separation` metres from the
        first, among the landmarks visible from the prior when options.restrict_to_prior
        (options.image_width / image_height are then required; with retry_all a restricted
        query that falls back is matched again against all of them), LO-RANSAC P3P, LM.
        options: a LandmarkQueryOptions (None: its defaults).  Returns a LandmarkQueryResult
        (pose is the prior when not refined).
        """
    def visible(self, prior: typing.Any, K: typing.Any, width: typing.SupportsInt | typing.SupportsIndex, height: typing.SupportsInt | typing.SupportsIndex, margin: typing.SupportsFloat | typing.SupportsIndex = 0.5, max_depth: typing.SupportsFloat | typing.SupportsIndex = 50.0) -> numpy.typing.NDArray[numpy.int64]:
        """
        Indices of landmarks projecting within the image grown by margin*(width, height),
        at depth (0, max_depth] from the prior pose (7,).
        """
    @property
    def codebook(self) -> PqCodebook:
        ...
    @property
    def codes(self) -> typing.Annotated[numpy.typing.NDArray[numpy.uint8], "[m, n]"]:
        ...
    @property
    def dim(self) -> int:
        ...
    @property
    def is_binary(self) -> bool:
        ...
    @property
    def positions(self) -> typing.Annotated[numpy.typing.NDArray[numpy.float32], "[m, 3]"]:
        ...
def from_model(model: sasse._core.Model) -> typing.Any:
    """
    The model's landmark map parsed in C++ (sasse::landmarks_from_model): None without an
    LMKS section, else a dict map (LandmarkMap), K (4,) [fx, fy, cx, cy], width, height,
    feature_kind, max_features, camera (the whole mapping camera, sasse._core.camera.Camera).
    Raises ValueError naming the section and byte offset.
    """
def hamming_search_2nn(codes: typing.Any, queries: typing.Any, candidates: typing.Any = None, *, positions: typing.Any = None, separation: typing.SupportsFloat | typing.SupportsIndex = 0.0) -> tuple[typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 2]"], typing.Annotated[numpy.typing.NDArray[numpy.float32], "[m, 2]"]]:
    """
    Hamming 2-NN: (index (q, 2) int64, Hamming distance (q, 2) float32) of packed queries
    (q, m) uint8 among packed landmarks (n, m); candidates and separation as pq_search_2nn.
    """
def pack_bits(bits: typing.Any) -> typing.Annotated[numpy.typing.NDArray[numpy.uint8], "[m, n]"]:
    """
    Bits (n, D) of 0 / 1 packed to (n, D / 8) uint8, as numpy.packbits(axis=1).
    """
def pq_search_2nn(codebook: PqCodebook, codes: typing.Any, queries: typing.Any, candidates: typing.Any = None, *, positions: typing.Any = None, separation: typing.SupportsFloat | typing.SupportsIndex = 0.0) -> tuple[typing.Annotated[numpy.typing.NDArray[numpy.int64], "[m, 2]"], typing.Annotated[numpy.typing.NDArray[numpy.float32], "[m, 2]"]]:
    """
    ADC 2-NN: (index (q, 2) int64, squared distance (q, 2) float32) of queries among
    coded landmarks (n, m); candidates: None (all) or landmark indices.  Index -1 and
    distance inf when fewer than two candidates.  separation > 0 (metres, with the
    landmark positions (n, 3)): the second is the nearest landmark that far from the
    first, among the 8 nearest (the 8th stands in when none is).
    """
DEFAULT_RATIO: float = 0.949999988079071
DEFAULT_SEPARATION: float = 0.0
DISTINCT_NEIGHBOURS: int = 8
