// libFuzzer harness over sasse::Model::from_bytes (coverage-guided, with sanitizers).
//
//   tests/fuzz/run.sh [seconds]      # builds with clang, seeds from tests/data/*.sasse
//
// Every input must either raise sasse::FormatError or give a model whose predictions
// are finite with unit quaternions; anything else (a crash, a sanitizer report, a leak,
// another exception type, a NaN pose) is a finding.
#include <sasse/sasse.hpp>

#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <vector>

namespace {

void check(const std::uint8_t* data, std::size_t size) {
  try {
    const sasse::Model m = sasse::Model::from_bytes(data, size, "<fuzz>");
    std::vector<float> x(static_cast<std::size_t>(m.dim()));
    for (std::size_t i = 0; i < x.size(); ++i) x[i] = static_cast<float>((i * 37 % 11)) - 5.0f;
    const sasse::Pose p = m.predict(x.data(), x.size());
    if (!p.allFinite() || std::abs(p.head<4>().norm() - 1.0) > 1e-9) std::abort();
  } catch (const sasse::FormatError&) {
  }
}

void put_u32(std::uint8_t* p, std::uint32_t v) {
  for (int i = 0; i < 4; ++i) p[i] = static_cast<std::uint8_t>(v >> (8 * i));
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  check(data, size);
  // Again with the payload size and both checksums made consistent, so that mutations
  // reach the section parser instead of stopping at the CRC check.
  if (size >= sasse::kHeaderBytes) {
    std::vector<std::uint8_t> b(data, data + size);
    const std::uint64_t payload = size - sasse::kHeaderBytes;
    put_u32(&b[8], static_cast<std::uint32_t>(sasse::kHeaderBytes));
    for (int i = 0; i < 8; ++i) b[32 + i] = static_cast<std::uint8_t>(payload >> (8 * i));
    put_u32(&b[40], sasse::crc32(b.data() + sasse::kHeaderBytes, payload));
    put_u32(&b[60], sasse::crc32(b.data(), 60));
    check(b.data(), b.size());
  }
  return 0;
}
