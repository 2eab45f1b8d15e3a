#pragma once
// The pose-codec fuzz target's check, also replayed by tests/test_fuzz_regressions.cpp.
// The pose codec (pose_codec.hpp): absolute and delta pose records read from arbitrary bits
// with an arbitrary valid config. Whatever reads back must re-encode to the same value, and a
// quantised pose must dequantise to a finite position and a unit quaternion.
// Input: 3 bytes of config (position bits, rotation bits, flags), optionally 16 bytes of
// world_min and step floats (flag bit 1), then the bit stream.
#include <cmath>
#include <cstdint>
#include <cstring>
#include <optional>
#include <span>

#include "vw/net/pose_codec.hpp"

namespace vwfuzz {

inline std::optional<vw::net::QuantisedPose> read_back(const vw::net::PoseCodecConfig& cfg,
                                                       bool delta,
                                                       const vw::net::QuantisedPose& base,
                                                       const vw::net::QuantisedPose& q) {
  vw::net::BitWriter w;
  if (delta) {
    vw::net::write_pose_delta(w, cfg, base, q);
  } else {
    vw::net::write_pose(w, cfg, q);
  }
  vw::net::BitReader r(w.bytes());
  auto back = delta ? vw::net::read_pose_delta(r, cfg, base) : vw::net::read_pose(r, cfg);
  if (!back || !r.ok() || r.bits_read() != w.bit_count()) return std::nullopt;
  return *back;
}

// False when a pose that read back does not re-encode to itself, or dequantises to a non-finite
// position or a non-unit quaternion.
inline bool pose_records_hold(const std::uint8_t* data, std::size_t size) {
  if (size < 3) return true;
  vw::net::PoseCodecConfig cfg;
  cfg.position_bits = static_cast<std::uint8_t>(1 + data[0] % 31);
  cfg.rotation_bits = static_cast<std::uint8_t>(4 + data[1] % 13);
  cfg.exact = (data[2] & 1) != 0;
  std::size_t at = 3;
  if ((data[2] & 2) != 0 && size >= at + 16) {
    float f[4];
    std::memcpy(f, data + at, sizeof f);
    cfg.world_min = {f[0], f[1], f[2]};
    cfg.position_step = f[3];
    at += 16;
  }
  if (!cfg.validate()) return true;
  vw::net::BitReader r(std::span<const std::uint8_t>(data + at, size - at));
  vw::net::QuantisedPose base{};
  for (int i = 0; i < 64 && r.ok() && r.bits_left() > 0; ++i) {
    const bool delta = i > 0 && r.read_bool();
    auto q = delta ? vw::net::read_pose_delta(r, cfg, base) : vw::net::read_pose(r, cfg);
    if (!q) break;
    if (read_back(cfg, delta, base, *q) != *q) return false;
    if (!cfg.exact) {
      const vw::Pose p = vw::net::dequantise(cfg, *q);
      if (!std::isfinite(p.p.x) || !std::isfinite(p.p.y) || !std::isfinite(p.p.z)) return false;
      const double n = std::sqrt(double(p.q.a) * p.q.a + double(p.q.b) * p.q.b +
                                 double(p.q.c) * p.q.c + double(p.q.d) * p.q.d);
      if (!(std::abs(n - 1.0) < 1e-3)) return false;
    }
    base = *q;
  }
  return true;
}

}  // namespace vwfuzz
