"""Landmark map refinement of the SASSE pose (issue #16).

The C++ core (``sasse._core.landmarks``, ``sasse._core.pose``) matches query local
features to product-quantized landmark descriptors and solves the absolute pose
(Lambda Twist P3P in LO-RANSAC, then Levenberg-Marquardt); this package trains the
product quantizer (:mod:`sasse.landmarks.pq`).
"""
from sasse.landmarks.pq import encode_pq, train_pq

__all__ = ["encode_pq", "train_pq"]
