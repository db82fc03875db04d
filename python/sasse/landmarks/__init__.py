"""Landmark map refinement of the SASSE pose.

The C++ core (``sasse._core.landmarks``, ``sasse._core.pose``) matches query local
features to product-quantized landmark descriptors and solves the absolute pose
(Lambda Twist P3P in LO-RANSAC, then Levenberg-Marquardt).  This package builds the
map from the training frames (:mod:`sasse.landmarks.build`: depth or triangulation,
voxel dedupe, coverage selection), trains the product quantizer
(:mod:`sasse.landmarks.pq`) and stores it in optional model-file sections
(:mod:`sasse.landmarks.mapfile`).  :func:`select_map` fits a map to a byte budget
(:mod:`sasse.landmarks.budget`); :mod:`sasse.landmarks.sfm` reads an SfM model's points.
"""
from sasse.landmarks.budget import select_map
from sasse.landmarks.build import build_map, rootsift
from sasse.landmarks.mapfile import LandmarkMapData
from sasse.landmarks.pq import encode_pq, train_pq

__all__ = ["LandmarkMapData", "build_map", "encode_pq", "rootsift", "select_map",
           "train_pq"]
