"""sasse: tiny, fast, descriptor-agnostic 6-DOF camera relocalization (Le et al.)."""
from sasse._core import __version__

__all__ = ["__version__"]
