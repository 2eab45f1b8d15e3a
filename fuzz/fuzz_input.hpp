#pragma once
// What the fuzz targets share: one input split into records, the key sealed seeds use, and a
// private temporary directory for the decoders that read files by path.

#include <unistd.h>
#include <array>
#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <optional>
#include <span>
#include <string>

namespace vwfuzz {

// Seeds seal datagrams with this key and the targets open them with it (fuzz/make_corpus.cpp).
inline std::array<std::uint8_t, 32> fuzz_key() {
  std::array<std::uint8_t, 32> k{};
  for (std::size_t i = 0; i < k.size(); ++i) k[i] = static_cast<std::uint8_t>(0xa0 + i);
  return k;
}

// Records: one u8 tag, a u16 little-endian length, then that many bytes (a short last record
// takes what is left). make_corpus.cpp writes inputs in this layout.
class Records {
 public:
  explicit Records(std::span<const std::uint8_t> bytes) : rest_(bytes) {}
  struct Record {
    std::uint8_t tag = 0;
    std::span<const std::uint8_t> bytes{};
  };
  std::optional<Record> next() {
    if (rest_.size() < 3) return std::nullopt;
    Record r{rest_[0], {}};
    const std::size_t len = rest_[1] | (std::size_t{rest_[2]} << 8);
    rest_ = rest_.subspan(3);
    r.bytes = rest_.first(std::min(len, rest_.size()));
    rest_ = rest_.subspan(r.bytes.size());
    return r;
  }

 private:
  std::span<const std::uint8_t> rest_;
};

// A directory of this process's own under the system's temporary directory (made once).
inline const std::filesystem::path& temp_dir() {
  static const std::filesystem::path dir = [] {
    auto d = std::filesystem::temp_directory_path() / ("vw-fuzz-" + std::to_string(::getpid()));
    std::filesystem::create_directories(d);
    return d;
  }();
  return dir;
}

// Writes the input to temp_dir()/name (replacing it) and returns the path.
inline std::string write_temp(const std::string& name, std::span<const std::uint8_t> bytes) {
  const auto path = temp_dir() / name;
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(reinterpret_cast<const char*>(bytes.data()),
            static_cast<std::streamsize>(bytes.size()));
  return path.string();
}

}  // namespace vwfuzz
