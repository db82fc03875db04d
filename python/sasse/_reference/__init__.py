"""Private numpy mirrors of the C++ core, for tests and benchmarks only.

Production code never imports this package (``tests/test_encodings.py`` checks it):
the core decodes, predicts and scores confidence in ``sasse._core``.  The mirrors
compute in float64 from the arrays of :meth:`sasse.SASSE.export_arrays`:

- :mod:`sasse._reference.codec`: word decoders (ieee, gray, thermometer counts);
- :mod:`sasse._reference.decoding`: sign and range decoders (``sasse/decode.hpp``);
- :mod:`sasse._reference.model`: routing, scores, safe decode, confidence
  (``sasse::Model``), re-exported here.
"""
from sasse._reference.model import (CONFIDENCE_FLOOR, MIN_SPAN, ROTATION_WEIGHT, confidence, decode_values,
                                    decode_words, flip_probability, predict, predict_with_confidence, route,
                                    router_margin, safe_decode, scores)

__all__ = ["route", "scores", "decode_words", "decode_values", "safe_decode", "predict", "router_margin",
           "flip_probability", "confidence", "predict_with_confidence", "ROTATION_WEIGHT", "MIN_SPAN",
           "CONFIDENCE_FLOOR"]
