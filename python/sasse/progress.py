"""Progress bars of the long steps (rendering, feature extraction), drawn by tqdm.

One rule for every caller: a bar is drawn on stderr only when it is asked for *and*
stderr is a terminal, so logs, pipes and CI output never fill with ``\\r`` lines; the
CLI's ``--quiet`` asks for none.
"""
from __future__ import annotations

import sys

__all__ = ["ProgressBar"]


class ProgressBar:
    """``update(k)`` / ``close()`` around :class:`tqdm.tqdm` (also a context manager).

    enabled : False never draws; True draws when ``stream`` (default ``sys.stderr``) is a
    TTY (tqdm's ``disable=None``).  ``unit`` names what is counted (``img``, ``frame``).
    """

    def __init__(self, total, desc="extract", enabled=True, stream=None, unit="img"):
        from tqdm import tqdm

        self.total, self.desc, self.n = total, desc, 0
        self.stream = stream if stream is not None else sys.stderr
        self._bar = tqdm(total=total, desc=desc, unit=unit, file=self.stream, leave=True,
                         disable=None if enabled else True, dynamic_ncols=True, mininterval=0.1)

    @property
    def enabled(self) -> bool:
        """Whether the bar is drawn (asked for, and the stream is a terminal)."""
        return not self._bar.disable

    def update(self, k=1):
        self.n += k
        self._bar.update(k)

    def close(self):
        self._bar.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
