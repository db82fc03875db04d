"""
Translation-only pose-graph refinement (paper Eq. pgo_translation)
"""
from __future__ import annotations
import numpy
import numpy.typing
import typing
__all__: list[str] = ['PoseSmoother', 'refine_translations']
class PoseSmoother:
    """
    Causal sliding-window translation refinement (online PGO).
    """
    def __init__(self, window: typing.SupportsInt | typing.SupportsIndex, *, estimate_scale: bool = False) -> None:
        ...
    def push(self, R: typing.Any, t_hat: typing.Any, t_rel: typing.Any = None, prior_weight: typing.Any = 1.0, edge_weight: typing.Any = 1.0) -> typing.Annotated[numpy.typing.NDArray[numpy.float64], "[3, 1]"]:
        """
        Add a frame: R (3, 3), t_hat (3,), t_rel (3,) = t_{n-1,n} in frame n-1 or None;
        weights scalar or (3, 3).  Returns the refined centre (3,) of this frame.
        """
    def push_pose(self, pose: typing.Any, t_rel: typing.Any = None, prior_weight: typing.Any = 1.0, edge_weight: typing.Any = 1.0) -> typing.Annotated[numpy.typing.NDArray[numpy.float64], "[7, 1]"]:
        """
        push() with a pose (7,); returns the pose with the refined centre.
        """
    def reset(self) -> None:
        ...
    @property
    def estimate_scale(self) -> bool:
        ...
    @property
    def scale(self) -> float:
        ...
    @property
    def size(self) -> int:
        ...
    @property
    def window(self) -> int:
        ...
    @property
    def window_estimate(self) -> typing.Annotated[numpy.typing.NDArray[numpy.float64], "[m, 3]"]:
        ...
def refine_translations(R: typing.Any, t_hat: typing.Any, edges: typing.Any, t_rel: typing.Any, prior_weights: typing.Any = None, edge_weights: typing.Any = None, *, estimate_scale: bool = False, solver: str = 'auto', scale_groups: typing.Any = None) -> typing.Any:
    """
    Refined centres t (T, 3) minimizing sum_e ||t_j - t_i - s R_i t_ij||^2_We +
    sum_i ||t_i - t^_i||^2_Pi with R fixed.  R: (T, 3, 3) or (T, 9); t_hat: (T, 3);
    edges: (E, 2) int; t_rel: (E, 3), t_ij in frame i; weights: None (1), scalar,
    (n,) or (n, 3, 3) information.  estimate_scale=True returns (t, s); with
    scale_groups (E,) int (one scale per group) it returns (t, s (G,)).
    solver: 'auto' | 'chain' | 'dense' | 'sparse'.  Raises ValueError on bad input.
    """
