"""Image descriptors for SASSE: local features (SIFT, RootSIFT, ORB), VLAD (numpy and
C++), Fisher vectors, batch extraction with a cache and processes, user descriptors.

>>> from sasse.features import ImageDescriptor, LocalFeatures, VLAD, extract  # doctest: +SKIP
>>> locs = extract(train_paths, LocalFeatures("sift"), n_jobs=2, cache_dir="cache").descriptors  # doctest: +SKIP
>>> desc = ImageDescriptor(LocalFeatures("sift"), VLAD(n_clusters=8)).fit(locs)  # doctest: +SKIP
>>> X = desc.aggregator.transform(locs)                # (n, 1024)  # doctest: +SKIP
"""
from sasse.features.descriptor import DESCRIPTORS, ImageDescriptor, make_descriptor
from sasse.features.extract import Extraction, extract
from sasse.features.external import load_descriptors
from sasse.features.fisher import FISHER_TAG, FisherVector
from sasse.features.local import LOCAL_KINDS, ImageReadError, LocalFeatures, read_image, to_gray
from sasse.features.vlad import VLAD, VLAD_TAG, vlad_numpy

__all__ = ["ImageDescriptor", "DESCRIPTORS", "make_descriptor", "LocalFeatures", "VLAD", "FisherVector", "vlad_numpy", "extract", "Extraction",
           "ImageReadError", "load_descriptors", "read_image", "to_gray", "LOCAL_KINDS", "VLAD_TAG",
           "FISHER_TAG"]
