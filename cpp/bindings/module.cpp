#include "bindings.hpp"

#include "sasse/version.hpp"

PYBIND11_MODULE(_core, m) {
  m.doc() = "sasse C++ core: bit decoders, model inference, VLAD aggregation, pose-graph refinement, absolute pose, landmark maps";
  m.attr("__version__") = sasse::version_string;
  bind_codec(m);
  bind_decode(m);
  bind_format(m);
  bind_model(m);
  bind_vlad(m);
  bind_pgo(m);
  bind_pose(m);
  bind_landmarks(m);
  bind_camera(m);
  bind_localizer(m);
  bind_tracker(m);
}
