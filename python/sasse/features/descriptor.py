"""An image descriptor: local features + an aggregator (VLAD or Fisher vector)."""
from __future__ import annotations

import hashlib
import json
import struct

import numpy as np

from sasse.features.fisher import FisherVector
from sasse import _core
from sasse.features.local import LOCAL_CODES, FeatureUnavailableError, LocalFeatures
from sasse.features.vlad import VLAD

__all__ = ["ImageDescriptor", "DESCRIPTORS", "PRESETS", "DESCRIPTOR_CHOICES", "LOCF_TAG", "make_descriptor",
           "check_descriptor_name"]

#: Descriptor names of the CLI: aggregator-localfeatures.
DESCRIPTORS = ("vlad-sift", "vlad-rootsift", "vlad-orb", "vlad-akaze", "vlad-brisk", "fisher-sift",
               "fisher-rootsift", "vlad-rootsift-map")

#: Named descriptor presets: overrides of :func:`make_descriptor`'s arguments, chosen on
#: the validation split of both demo scenes by ``sasse experiment latency`` (docs/results.md,
#: "Accuracy-latency frontier of the image path").  ``fast``: ORB-VLAD (1000 features, 8
#: levels, K = 8, d = 2048) on the image shrunk to 1/4 (160 x 120 for 640 x 480).  Rule,
#: fixed before reading the test split: among the configurations with a query (decoded
#: frame to pose) <= 5 ms of one core and both validation median errors <= 2x the
#: default's on both scenes, the lowest mean over the scenes of sqrt(t r) / the default's.
#: Measured: 1.07 / 1.74 ms a query (room / hall) against 79 / 112 ms for the default.
PRESETS = {
    "fast": {"descriptor": "vlad-orb", "max_features": 1000, "orb_levels": 8, "downscale": 4, "n_clusters": 8},
}
#: What ``sasse train --descriptor`` accepts: a descriptor name or a preset.
DESCRIPTOR_CHOICES = DESCRIPTORS + tuple(PRESETS)

#: Optional section of the scale settings a VLAD / FISH head has no field for
#: (docs/model-format.md): u32 version (1), u32 local kind code, u32 octaves (0xFFFFFFFF:
#: OpenCV's default), u32 downscale.  Written only when they differ from the defaults.
LOCF_TAG = b"LOCF"
_LOCF = struct.Struct("<IIII")
_LOCF_DEFAULT_OCTAVES = 0xFFFFFFFF


def _local_code(local) -> int:
    """The local-feature table code of ``local``: a user's kind (``UserLocalFeatures``,
    a row of the file's LKND) has its own code, the others the table's."""
    user = getattr(local, "user_kind", None)
    return int(user.code) if user is not None else LOCAL_CODES[local.kind]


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
        body = self.aggregator.to_section(_local_code(self.local), self.local.max_features,
                                           self.local.orb_levels)
        return {"local": self.local.params(), "aggregator": self.aggregator.params(),
                "fitted_sha256": hashlib.sha256(body).hexdigest()}

    def metadata(self) -> dict:
        m = {**self.aggregator.params(), "local": self.local.kind, "max_features": self.local.max_features,
             "orb_levels": self.local.orb_levels, "dim": int(self.dim)}
        if not self.local.default_scales:
            m.update(octaves=self.local.octaves, downscale=self.local.downscale)
        return m

    def section(self):
        """``(tag, body, flags)`` of the aggregator for :func:`sasse.model_io.save`'s
        ``extra_sections`` (optional section, flags 0)."""
        return (self.aggregator.tag,
                self.aggregator.to_section(_local_code(self.local), self.local.max_features,
                                           self.local.orb_levels), 0)

    def sections(self) -> list:
        """Every section the descriptor needs: :meth:`section`, plus ``LOCF`` when the
        local features' octaves or downscale are not the defaults."""
        out = [self.section()]
        if not self.local.default_scales:
            o = _LOCF_DEFAULT_OCTAVES if self.local.octaves is None else self.local.octaves
            out.append((LOCF_TAG, _LOCF.pack(1, _local_code(self.local), o, self.local.downscale), 0))
        return out

    def parameter_bytes(self, as_float64=False) -> int:
        return self.aggregator.parameter_bytes(as_float64)

    @classmethod
    def from_model(cls, model) -> "ImageDescriptor | None":
        """The descriptor stored in a loaded model (``sasse._core.Model``), None without a
        VLAD / FISH section.  The sections are parsed and validated by the C++ reader
        (``_core.descriptor_section``); this only builds the Python objects."""
        d = _core.descriptor_section(model)
        if d is None:
            return None
        o = d["options"]
        if d["kind"] == "vlad":
            agg = VLAD(n_clusters=d["K"], intra_norm=bool(o & 1), power_norm=bool(o & 2),
                       l2_norm=bool(o & 4)).set_codebook(d["codebook"])
        else:
            agg = FisherVector(n_components=d["K"], power_norm=bool(o & 1), l2_norm=bool(o & 2))
            agg.set_gmm(d["weights"], d["means"], d["variances"])
        kinds = {v: k for k, v in LOCAL_CODES.items()}
        user = next((r for r in _core.local_features(model) if r["user"] and r["code"] == d["local"]), None)
        if user is not None:                 # a user's own kind: sasse has no extractor for it
            from sasse.features.hloc import UserLocalFeatures, user_kind_of

            return cls(UserLocalFeatures(user_kind_of(user), d["max_features"]), agg)
        if d["local"] not in kinds:
            raise ValueError(f"descriptor sections: local feature kind {d['local']} has no extractor here "
                             f"(this version extracts {', '.join(f'{c} ({k})' for k, c in LOCAL_CODES.items())})")
        try:
            lf = LocalFeatures(kinds[d["local"]], d["max_features"], d["orb_levels"], octaves=d["octaves"],
                               downscale=d["downscale"])
        except FeatureUnavailableError:
            raise
        except ValueError as e:
            raise ValueError(f"descriptor sections: {e}") from None
        return cls(lf, agg)

    def __repr__(self):
        return f"ImageDescriptor({self.local!r}, {json.dumps(self.aggregator.params())})"


def check_descriptor_name(name) -> str:
    """``name`` if it is a descriptor or a preset (:data:`DESCRIPTOR_CHOICES`), else ValueError."""
    if name not in DESCRIPTOR_CHOICES:
        raise ValueError(f"descriptor must be one of {DESCRIPTOR_CHOICES}, got {name!r}")
    return name


def make_descriptor(name: str, max_features: int | None = None, seed: int = 0, *, orb_levels: int = 8,
                    octaves=None, downscale: int = 1, n_clusters: int = 8) -> "ImageDescriptor":
    """The :class:`ImageDescriptor` of a CLI descriptor name (:data:`DESCRIPTORS`: VLAD
    with ``n_clusters`` codewords or a Fisher vector of ``max_features`` local features
    per image, default 1000) or of a preset (:data:`PRESETS`, whose settings replace the
    keyword arguments; ``max_features`` still overrides the preset's when given)."""
    if name in PRESETS:
        p = dict(PRESETS[name])
        if max_features is not None:
            p["max_features"] = max_features
        return make_descriptor(p.pop("descriptor"), seed=seed, **p)
    check_descriptor_name(name)
    agg, local = name.split("-", 1)
    aggregator = VLAD(n_clusters=n_clusters, random_state=seed) if agg == "vlad" else FisherVector(random_state=seed)
    return ImageDescriptor(LocalFeatures(local, 1000 if max_features is None else max_features, orb_levels,
                                         octaves=octaves, downscale=downscale), aggregator)
