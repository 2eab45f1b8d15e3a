#pragma once
// The pose encoding: quantised positions and "smallest three" orientations, bit-packed. Pure.
// docs/PROTOCOL.md, "Pose encoding", gives the bits and the error bounds.
//
//   vw::net::PoseCodecConfig cfg;                       // 0.5 mm steps, 21 bits/axis, 13-bit rot
//   auto q = vw::net::quantise(cfg, pose);              // what goes on the wire
//   vw::Pose back = vw::net::dequantise(cfg, q);        // what every client reconstructs
//   // |back.p - pose.p| <= cfg.position_error_bound(), angle <= cfg.rotation_error_bound()
//   vw::net::BitWriter w; vw::net::write_pose(w, cfg, q);
//   vw::net::BitReader r(w.bytes()); auto q2 = vw::net::read_pose(r, cfg);  // r.ok() after

#include <array>
#include <cstddef>
#include <cstdint>
#include <span>
#include <vector>

#include "vw/geometry/pose.hpp"
#include "vw/geometry/types.hpp"

namespace vw::net {

// ---- Bits -------------------------------------------------------------------------------------

// Bits go least-significant first, filling byte 0 from its bit 0, then byte 1, ...
class BitWriter {
 public:
  void write(std::uint64_t value, unsigned bits);  // bits in [0, 64]; higher bits of value ignored
  void write_bool(bool b) { write(b ? 1u : 0u, 1); }
  // Exp-Golomb order 0: v + 1 in n bits, preceded by n - 1 zeros (0 -> "1", 1 -> "010", ...).
  void write_exp_golomb(std::uint32_t v);
  std::size_t bit_count() const { return bits_; }
  std::size_t byte_count() const { return (bits_ + 7) / 8; }
  const std::vector<std::uint8_t>& bytes() const { return bytes_; }
  std::vector<std::uint8_t> take() { return std::move(bytes_); }
  void truncate(std::size_t bit_count);  // drop everything written after bit_count bits
  void clear();

 private:
  std::vector<std::uint8_t> bytes_;
  std::size_t bits_ = 0;
};

// Bounds-checked: reading past the end returns 0 and makes the reader failed (sticky), never UB.
class BitReader {
 public:
  explicit BitReader(std::span<const std::uint8_t> bytes) : bytes_(bytes) {}
  std::uint64_t read(unsigned bits);
  bool read_bool() { return read(1) != 0; }
  std::uint32_t read_exp_golomb();  // more than 32 leading zeros: failed
  bool ok() const { return !failed_; }
  std::size_t bits_read() const { return pos_; }
  std::size_t bits_left() const { return bytes_.size() * 8 - pos_; }

 private:
  std::span<const std::uint8_t> bytes_;
  std::size_t pos_ = 0;
  bool failed_ = false;
};

// Signed values as unsigned: 0, -1, 1, -2, ... -> 0, 1, 2, 3, ...
inline std::uint64_t zigzag(std::int64_t v) {
  return (static_cast<std::uint64_t>(v) << 1) ^ static_cast<std::uint64_t>(v >> 63);
}
inline std::int64_t unzigzag(std::uint64_t u) {
  return static_cast<std::int64_t>(u >> 1) ^ -static_cast<std::int64_t>(u & 1);
}

// ---- The codec --------------------------------------------------------------------------------

struct PoseCodecConfig {
  // Positions: q = round((p - world_min) / position_step) per axis, clamped to
  // [0, 2^position_bits - 1]. Defaults: 0.5 mm steps over 1048.576 m, centred on the origin.
  Vec3 world_min{-524.288f, -524.288f, -524.288f};
  float position_step = 0.0005f;
  std::uint8_t position_bits = 21;  // 1..31
  // Orientations: smallest three, rotation_bits per component (4..16); 13 keeps the rotation
  // error under 0.035 degrees.
  std::uint8_t rotation_bits = 13;
  // Debug: IEEE-754 floats, exact (no quantisation; 224 bits per pose).
  bool exact = false;

  Result<void> validate() const;
  Vec3 world_max() const;  // world_min + step * (2^bits - 1)
  bool in_range(const Vec3& p) const;
  // Bounds for every pose with its position inside [world_min, world_max] and |q| = 1:
  // Euclidean position error (metres) and rotation angle error (radians). 0 in exact mode.
  double position_error_bound() const;
  double rotation_error_bound() const;
  // Bits of one pose written absolutely (3 * position_bits + 2 + 3 * rotation_bits).
  unsigned absolute_pose_bits() const;
};

// The default config's figures, for docs and tests.
PoseCodecConfig default_codec();

// The quantised pose; equality is "the same on the wire". Quantised mode: v[0..2] position
// steps, v[3] index of the dropped (largest) component (0 = a .. 3 = d), v[4..6] the other three
// in order, as codes 0 .. 2^B - 2 with 2^(B-1) - 1 meaning 0 (so the identity is exact). Exact
// mode: v[0..2] float bits of p.x, p.y, p.z; v[3..6] of q.a, q.b, q.c, q.d.
struct QuantisedPose {
  std::array<std::uint32_t, 7> v{};
  // Word by word, inline: the defaulted one called memcmp, 8% of a 1,000-client tick.
  bool operator==(const QuantisedPose& o) const {
    std::uint32_t diff = 0;
    for (std::size_t i = 0; i < v.size(); ++i) diff |= v[i] ^ o.v[i];
    return diff == 0;
  }
};

// Never fails: a non-finite position component becomes world_min on that axis, an
// out-of-range one is clamped, a zero or non-finite quaternion becomes the identity; the
// quaternion is normalised first. q and -q give the same code.
QuantisedPose quantise(const PoseCodecConfig& cfg, const Pose& pose);
// Unit quaternion, with the dropped component positive.
Pose dequantise(const PoseCodecConfig& cfg, const QuantisedPose& q);

// Absolute form: the bits of absolute_pose_bits() (exact mode: 7 floats, 224 bits).
void write_pose(BitWriter& w, const PoseCodecConfig& cfg, const QuantisedPose& q);
// Fails on running out of bits and on values no encoder writes.
Result<QuantisedPose> read_pose(BitReader& r, const PoseCodecConfig& cfg);

// Delta form against a baseline value both sides hold (snapshot.hpp uses it); falls back to
// the absolute form field by field where the delta would not pay. Exact mode: absolute.
void write_pose_delta(BitWriter& w, const PoseCodecConfig& cfg, const QuantisedPose& base,
                      const QuantisedPose& q);
Result<QuantisedPose> read_pose_delta(BitReader& r, const PoseCodecConfig& cfg,
                                      const QuantisedPose& base);

}  // namespace vw::net
