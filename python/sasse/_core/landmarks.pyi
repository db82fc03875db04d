"""
Landmark map: PQ descriptors, ADC 2-NN matching, pose refinement
"""
from __future__ import annotations
import numpy
import numpy.typing
import sasse._core
import typing
__all__: list[str] = ['DEFAULT_RATIO', 'DEFAULT_SEPARATION', 'DISTINCT_NEIGHBOURS', 'LandmarkMap', 'PqCodebook', 'from_model', 'pq_search_2nn']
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
class LandmarkMap:
    """
    Landmark positions with PQ descriptor codes.
    """
    def __init__(self, positions: typing.Any, codes: typing.Any, codebook: PqCodebook) -> None:
        """
        positions: (n, 3) world metres; codes: (n, m) uint8.
        """
    def __len__(self) -> int:
        ...
    def localize(self, keypoints: typing.Any, descriptors: typing.Any, K: typing.Any, prior: typing.Any, *, ratio: typing.SupportsFloat | typing.SupportsIndex = 0.949999988079071, separation: typing.SupportsFloat | typing.SupportsIndex = 0.05000000074505806, restrict_to_prior: bool = True, retry_all: bool = True, image_size: typing.Any = None, margin: typing.SupportsFloat | typing.SupportsIndex = 0.5, max_depth: typing.SupportsFloat | typing.SupportsIndex = 50.0, min_inliers: typing.SupportsInt | typing.SupportsIndex = 12, threshold: typing.SupportsFloat | typing.SupportsIndex = 4.0, max_iterations: typing.SupportsInt | typing.SupportsIndex = 10000, seed: typing.SupportsInt | typing.SupportsIndex = 0) -> dict:
        """
        Refine the prior pose (7,) from keypoints (q, 2) pixels and descriptors (q, d):
        ADC 2-NN + ratio test, the second neighbour at least `separation` metres from the
        first, among the landmarks visible from the prior when restrict_to_prior
        (image_size = (width, height) is then required; with retry_all a restricted query
        that falls back is matched again against all of them), LO-RANSAC P3P, LM.
        Returns a dict: pose (the prior when not refined), refined, retried_all,
        num_candidates, num_matches, num_inliers, inlier_ratio, confidence,
        seconds_matching, seconds_ransac.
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
    def positions(self) -> typing.Annotated[numpy.typing.NDArray[numpy.float32], "[m, 3]"]:
        ...
def from_model(model: sasse._core.Model) -> typing.Any:
    """
    The model's landmark map parsed in C++ (sasse::landmarks_from_model): None without an
    LMKS section, else a dict map (LandmarkMap), K (4,) [fx, fy, cx, cy], width, height,
    feature_kind, max_features, camera (the whole mapping camera, sasse._core.camera.Camera).
    Raises ValueError naming the section and byte offset.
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
DEFAULT_SEPARATION: float = 0.05000000074505806
DISTINCT_NEIGHBOURS: int = 8
