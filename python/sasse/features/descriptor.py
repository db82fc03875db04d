"""An image descriptor: local features + an aggregator (VLAD or Fisher vector)."""
from __future__ import annotations

import hashlib
import json

import numpy as np

from sasse.features.fisher import FISHER_TAG, FisherVector
from sasse.features.local import LOCAL_CODES, LOCAL_KINDS, LocalFeatures
from sasse.features.vlad import VLAD, VLAD_TAG

__all__ = ["ImageDescriptor", "DESCRIPTORS", "make_descriptor"]

#: Descriptor names of the CLI: aggregator-localfeatures.
DESCRIPTORS = ("vlad-sift", "vlad-rootsift", "vlad-orb", "fisher-sift", "fisher-rootsift")

_AGGREGATORS = {VLAD_TAG: VLAD, FISHER_TAG: FisherVector}


class ImageDescriptor:
    """``compute(image) = aggregator.encode(local.compute(image))``.

    Parameters
    ----------
    local : LocalFeatures, default SIFT, 1000 features
    aggregator : VLAD or FisherVector, default ``VLAD()`` (K = 8)
        Fitted with :meth:`fit` on the local descriptors of training images.
    """

    def __init__(self, local: LocalFeatures | None = None, aggregator=None):
        self.local = local if local is not None else LocalFeatures()
        self.aggregator = aggregator if aggregator is not None else VLAD()
        if not isinstance(self.local, LocalFeatures):
            raise ValueError(f"local must be a LocalFeatures, got {type(self.local).__name__}")
        if not isinstance(self.aggregator, (VLAD, FisherVector)):
            raise ValueError(f"aggregator must be a VLAD or FisherVector, got {type(self.aggregator).__name__}")

    @property
    def kind(self) -> str:
        return self.aggregator.kind

    @property
    def dim(self) -> int:
        return self.aggregator.dim

    def fit(self, locals_):
        """Fit the aggregator on local descriptors (list of (n_i, D) arrays); returns self."""
        self.aggregator.fit(locals_)
        if self.aggregator.n_features_in_ != self.local.dim:
            raise ValueError(f"local descriptors have D = {self.aggregator.n_features_in_}, "
                             f"expected {self.local.dim} for {self.local.kind}")
        return self

    def encode(self, local_descriptors) -> np.ndarray:
        return self.aggregator.encode(local_descriptors)

    def compute(self, image) -> np.ndarray:
        """Global descriptor ``(d,)`` float32 of an image (path or array)."""
        return self.aggregator.encode(self.local.compute(image))

    def params(self) -> dict:
        """Everything the descriptor depends on, for the extraction cache key (the fitted
        parameters enter as a SHA-256 of their bytes)."""
        body = self.aggregator.to_section(LOCAL_CODES[self.local.kind], self.local.max_features,
                                           self.local.orb_levels)
        return {"local": self.local.params(), "aggregator": self.aggregator.params(),
                "fitted_sha256": hashlib.sha256(body).hexdigest()}

    def metadata(self) -> dict:
        return {**self.aggregator.params(), "local": self.local.kind, "max_features": self.local.max_features,
                "orb_levels": self.local.orb_levels, "dim": int(self.dim)}

    def section(self):
        """``(tag, body, flags)`` for :func:`sasse.model_io.save`'s ``extra_sections``
        (optional section, flags 0)."""
        return (self.aggregator.tag,
                self.aggregator.to_section(LOCAL_CODES[self.local.kind], self.local.max_features,
                                           self.local.orb_levels), 0)

    def parameter_bytes(self, as_float64=False) -> int:
        return self.aggregator.parameter_bytes(as_float64)

    @classmethod
    def from_sections(cls, sections: dict) -> "ImageDescriptor":
        """The descriptor stored in a model's ``extra_sections`` (tag -> bytes)."""
        found = [t for t in _AGGREGATORS if t.decode() in sections]
        if len(found) != 1:
            raise ValueError(f"model must hold exactly one descriptor section (VLAD or FISH), "
                             f"found {sorted(t for t in sections)}")
        agg, local, maxf, levels = _AGGREGATORS[found[0]].from_section(sections[found[0].decode()])
        return cls(LocalFeatures(LOCAL_KINDS[local], maxf, levels), agg)

    def __repr__(self):
        return f"ImageDescriptor({self.local!r}, {json.dumps(self.aggregator.params())})"


def make_descriptor(name: str, max_features: int = 1000, seed: int = 0) -> "ImageDescriptor":
    """The :class:`ImageDescriptor` of a CLI descriptor name (:data:`DESCRIPTORS`), VLAD
    with 8 codewords or a Fisher vector, ``max_features`` local features per image."""
    if name not in DESCRIPTORS:
        raise ValueError(f"descriptor must be one of {DESCRIPTORS}, got {name!r}")
    agg, local = name.split("-")
    aggregator = VLAD(n_clusters=8, random_state=seed) if agg == "vlad" else FisherVector(random_state=seed)
    return ImageDescriptor(LocalFeatures(local, max_features), aggregator)
