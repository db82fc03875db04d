// sasse_localize MODEL DESCRIPTORS [--threads N]
// sasse_localize MODEL --features FEATURES
//
// Loads a .sasse model and a file of descriptors (raw little-endian float32, n x d
// row-major, d taken from the model) and prints one pose per line:
//   qw qx qy qz tx ty tz
// With --threads N, N threads also predict every descriptor concurrently on the same
// model, and the program fails if any of them disagrees with the serial result.
//
// With --features, the whole query of one image through sasse::Localizer: FEATURES
// holds its local features (little-endian: u32 n, u32 D, n x 2 float64 keypoints in
// pixels, n x D float32 descriptors, row-major), as any extractor (OpenCV C++, ...)
// would give them; the program prints the pose, then "refined INLIERS".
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

std::uint32_t read_u32(std::istream& in) {
  unsigned char b[4];
  in.read(reinterpret_cast<char*>(b), 4);
  return static_cast<std::uint32_t>(b[0]) | (static_cast<std::uint32_t>(b[1]) << 8) |
         (static_cast<std::uint32_t>(b[2]) << 16) | (static_cast<std::uint32_t>(b[3]) << 24);
}

int localize_features(const std::string& model_path, const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::runtime_error(path + ": cannot open");
  const std::uint32_t n = read_u32(in), D = read_u32(in);
  if (!in || n > (1u << 24) || D == 0 || D > (1u << 16)) throw std::runtime_error(path + ": bad header");
  sasse::RowMatrixX2d keypoints(n, 2);
  sasse::RowMatrixXf descriptors(n, D);
  static_assert(sizeof(double) == 8 && sizeof(float) == 4, "IEEE doubles and floats");
  in.read(reinterpret_cast<char*>(keypoints.data()), static_cast<std::streamsize>(8) * 2 * n);
  in.read(reinterpret_cast<char*>(descriptors.data()), static_cast<std::streamsize>(4) * n * D);
  if (!in) throw std::runtime_error(path + ": truncated");
  const sasse::Localizer loc = sasse::Localizer::load(model_path);
  const sasse::LocalizationResult r = loc.localize(keypoints, descriptors);
  const sasse::Pose& p = r.pose;
  std::printf("%.17g %.17g %.17g %.17g %.17g %.17g %.17g\n", p[0], p[1], p[2], p[3], p[4], p[5], p[6]);
  std::printf("%d %d\n", r.refined ? 1 : 0, r.num_inliers);
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  const bool features = argc == 4 && std::strcmp(argv[2], "--features") == 0;
  if (!features && argc != 3 && !(argc == 5 && std::strcmp(argv[3], "--threads") == 0)) {
    std::cerr << "usage: sasse_localize MODEL DESCRIPTORS [--threads N]\n"
                 "       sasse_localize MODEL --features FEATURES\n";
    return 2;
  }
  try {
    if (features) return localize_features(argv[1], argv[3]);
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
