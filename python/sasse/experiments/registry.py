"""The experiment registry and the markdown section each experiment returns.

An experiment is a function ``fn(ctx, out) -> Section``: ``ctx`` is a
:class:`sasse.experiments.context.Context` (dataset, cached descriptors, split, seeds,
``ctx.evaluate_sasse``, ``ctx.peer_rows``), ``out`` the folder it writes its CSV and
PNG files into.  Register one with :func:`register`; ``sasse experiment NAME`` and
``all`` pick it up (``all`` runs every registered experiment in registration order).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from sasse.report import markdown_table

__all__ = ["Experiment", "Section", "EXPERIMENTS", "register"]


@dataclass
class Section:
    """Markdown of one experiment: text, tables and images, rendered relative to any folder."""

    title: str
    parts: list = field(default_factory=list)
    files: list = field(default_factory=list)        # every CSV / PNG written
    data: dict = field(default_factory=dict)         # results for other code (e.g. the scaling fits)

    def text(self, text: str):
        self.parts.append(("text", text.rstrip() + "\n"))

    def table(self, rows, columns=None):
        self.parts.append(("text", markdown_table(rows, columns) + "\n"))

    def image(self, path, caption: str):
        self.parts.append(("image", Path(path), caption))
        self.files.append(Path(path))

    def csv(self, path):
        self.files.append(Path(path))
        self.parts.append(("csv", Path(path)))

    def markdown(self, relative_to, level: int = 2) -> str:
        out = [f"{'#' * level} {self.title}\n"]
        for p in self.parts:
            if p[0] == "text":
                out.append(p[1])
            else:
                rel = Path(os.path.relpath(p[1], Path(relative_to))).as_posix()
                out.append(f"![{p[2]}]({rel})\n" if p[0] == "image" else f"Data: [`{rel}`]({rel})\n")
        return "\n".join(out)


@dataclass
class Experiment:
    name: str
    title: str
    fn: Callable
    summary: str


#: NAME -> Experiment, in registration order.
EXPERIMENTS: dict = {}


def register(name: str, title: str, summary: str = ""):
    """Decorator: ``@register("confidence", "Per-query confidence")`` on ``fn(ctx, out) -> Section``."""
    if name == "all":
        raise ValueError("'all' is reserved: it runs every registered experiment")

    def deco(fn):
        if name in EXPERIMENTS:
            raise ValueError(f"experiment {name!r} is already registered")
        EXPERIMENTS[name] = Experiment(name, title, fn, summary or (fn.__doc__ or "").strip().split("\n")[0])
        return fn

    return deco
