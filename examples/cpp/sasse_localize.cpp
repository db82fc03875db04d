// sasse_localize MODEL DESCRIPTORS [--threads N]
//
// Loads a .sasse model and a file of descriptors (raw little-endian float32, n x d
// row-major, d taken from the model) and prints one pose per line:
//   qw qx qy qz tx ty tz
// With --threads N, N threads also predict every descriptor concurrently on the same
// model, and the program fails if any of them disagrees with the serial result.
#include <sasse/sasse.hpp>

#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <iostream>
#include <string>
#include <thread>
#include <vector>

namespace {

std::vector<float> read_descriptors(const std::string& path, int d) {
  std::ifstream in(path, std::ios::binary | std::ios::ate);
  if (!in) throw std::runtime_error(path + ": cannot open");
  const std::streamsize bytes = in.tellg();
  const std::streamsize row = static_cast<std::streamsize>(d) * 4;
  if (bytes % row != 0)
    throw std::runtime_error(path + ": " + std::to_string(bytes) +
                             " bytes is not a whole number of rows of d = " + std::to_string(d) +
                             " float32");
  std::vector<unsigned char> raw(static_cast<std::size_t>(bytes));
  in.seekg(0);
  in.read(reinterpret_cast<char*>(raw.data()), bytes);
  std::vector<float> out(raw.size() / 4);
  for (std::size_t i = 0; i < out.size(); ++i) {
    const std::uint32_t u = static_cast<std::uint32_t>(raw[4 * i]) |
                            (static_cast<std::uint32_t>(raw[4 * i + 1]) << 8) |
                            (static_cast<std::uint32_t>(raw[4 * i + 2]) << 16) |
                            (static_cast<std::uint32_t>(raw[4 * i + 3]) << 24);
    out[i] = sasse::bits_to_float(u);
  }
  return out;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 3 && !(argc == 5 && std::strcmp(argv[3], "--threads") == 0)) {
    std::cerr << "usage: sasse_localize MODEL DESCRIPTORS [--threads N]\n";
    return 2;
  }
  try {
    const sasse::Model model = sasse::Model::load(argv[1]);
    const int d = model.dim();
    const std::vector<float> X = read_descriptors(argv[2], d);
    const std::size_t n = X.size() / static_cast<std::size_t>(d);
    std::vector<sasse::Pose> poses(n);
    for (std::size_t i = 0; i < n; ++i) poses[i] = model.predict(X.data() + i * d, d);

    if (argc == 5) {
      const int threads = std::atoi(argv[4]);
      std::vector<int> mismatches(static_cast<std::size_t>(threads > 0 ? threads : 0), 0);
      std::vector<std::thread> pool;
      for (int t = 0; t < threads; ++t)
        pool.emplace_back([&, t] {
          for (int rep = 0; rep < 20; ++rep)
            for (std::size_t i = 0; i < n; ++i)
              if (model.predict(X.data() + i * d, d) != poses[i]) ++mismatches[t];
        });
      for (auto& th : pool) th.join();
      for (int t = 0; t < threads; ++t)
        if (mismatches[t]) {
          std::cerr << "thread " << t << ": " << mismatches[t] << " predictions differ\n";
          return 1;
        }
    }
    for (const sasse::Pose& p : poses)
      std::printf("%.17g %.17g %.17g %.17g %.17g %.17g %.17g\n", p[0], p[1], p[2], p[3], p[4],
                  p[5], p[6]);
  } catch (const sasse::FormatError& e) {
    std::cerr << "model file error: " << e.what() << "\n";
    return 1;
  } catch (const std::exception& e) {
    std::cerr << "error: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
