// Bit packing and the pose encoding (docs/PROTOCOL.md, "Pose encoding").
#include "vw/net/pose_codec.hpp"

#include <algorithm>
#include <bit>
#include <cmath>
#include <limits>
#include <string>

namespace vw::net {

// ---- Bits -------------------------------------------------------------------------------------

void BitWriter::write(std::uint64_t value, unsigned bits) {
  if (bits == 0) return;
  if (bits < 64) value &= (std::uint64_t{1} << bits) - 1;
  // A byte at a time, not a bit run at a time: the new bytes are zeroed by the resize, so each is
  // or-ed (the first, partly written) or stored.
  const std::size_t end = (bits_ + bits + 7) / 8;
  if (bytes_.size() < end) bytes_.resize(end, 0);
  std::uint8_t* p = bytes_.data() + bits_ / 8;
  const unsigned offset = static_cast<unsigned>(bits_ % 8);
  bits_ += bits;
  *p = static_cast<std::uint8_t>(*p | (value << offset));
  const unsigned first = 8 - offset;
  if (bits <= first) return;
  value >>= first;
  bits -= first;
  for (++p; bits > 0; ++p) {
    *p = static_cast<std::uint8_t>(value);
    value >>= 8;
    bits = bits > 8 ? bits - 8 : 0;
  }
}

void BitWriter::write_exp_golomb(std::uint32_t v) {
  const std::uint64_t x = std::uint64_t{v} + 1;
  const unsigned n = static_cast<unsigned>(std::bit_width(x));  // 1..33
  write(0, n - 1);
  write(1, 1);
  write(x, n - 1);  // the bits below the leading one
}

void BitWriter::truncate(std::size_t bit_count) {
  if (bit_count >= bits_) return;
  bits_ = bit_count;
  bytes_.resize((bits_ + 7) / 8);
  if (const unsigned offset = static_cast<unsigned>(bits_ % 8); offset != 0) {
    bytes_.back() = static_cast<std::uint8_t>(bytes_.back() & ((1u << offset) - 1));
  }
}

void BitWriter::clear() {
  bytes_.clear();
  bits_ = 0;
}

std::uint64_t BitReader::read(unsigned bits) {
  if (failed_ || bits > 64 || bits > bits_left()) {
    failed_ = true;
    pos_ = bytes_.size() * 8;
    return 0;
  }
  std::uint64_t value = 0;
  unsigned got = 0;
  while (got < bits) {
    const unsigned offset = static_cast<unsigned>(pos_ % 8);
    const unsigned n = std::min(8u - offset, bits - got);
    const std::uint64_t chunk = (std::uint64_t{bytes_[pos_ / 8]} >> offset) & ((1u << n) - 1);
    value |= chunk << got;
    got += n;
    pos_ += n;
  }
  return value;
}

std::uint32_t BitReader::read_exp_golomb() {
  unsigned zeros = 0;
  while (!read_bool()) {
    if (failed_ || ++zeros > 32) {
      failed_ = true;
      return 0;
    }
  }
  const std::uint64_t x = (std::uint64_t{1} << zeros) | read(zeros);
  if (x - 1 > std::numeric_limits<std::uint32_t>::max()) {
    failed_ = true;
    return 0;
  }
  return static_cast<std::uint32_t>(x - 1);
}

// ---- Config -----------------------------------------------------------------------------------

namespace {

constexpr double kInvSqrt2 = 0.70710678118654752440;
constexpr double kSqrt3 = 1.73205080756887729353;

std::uint32_t max_code(unsigned bits) {
  return static_cast<std::uint32_t>((std::uint64_t{1} << bits) - 1);
}

// One smallest-three component: codes 0 .. 2 * centre (centre = 2^(B-1) - 1) for
// [-1/sqrt2, 1/sqrt2], so that 0 and +-1/sqrt2 (the identity, quarter turns) are exact; the
// top code 2^B - 1 is never written.
std::uint32_t rotation_centre(unsigned bits) {
  return (std::uint32_t{1} << (bits - 1)) - 1;
}
double rotation_step(unsigned bits) {
  return kInvSqrt2 / static_cast<double>(rotation_centre(bits));
}

}  // namespace

Result<void> PoseCodecConfig::validate() const {
  if (exact) return {};
  if (!std::isfinite(world_min.x) || !std::isfinite(world_min.y) || !std::isfinite(world_min.z)) {
    return fail("pose codec: world_min must be finite");
  }
  if (!std::isfinite(position_step) || !(position_step > 0.0f)) {
    return fail("pose codec: position_step must be a positive number of metres");
  }
  if (position_bits < 1 || position_bits > 31) {
    return fail("pose codec: position_bits is " + std::to_string(position_bits) +
                "; expected 1 to 31");
  }
  if (rotation_bits < 4 || rotation_bits > 16) {
    return fail("pose codec: rotation_bits is " + std::to_string(rotation_bits) +
                "; expected 4 to 16");
  }
  const Vec3 hi = world_max();
  if (!std::isfinite(hi.x) || !std::isfinite(hi.y) || !std::isfinite(hi.z)) {
    return fail("pose codec: world_min + position_step * 2^position_bits overflows a float");
  }
  return {};
}

Vec3 PoseCodecConfig::world_max() const {
  const double span = double(position_step) * double(max_code(position_bits));
  return Vec3{float(double(world_min.x) + span), float(double(world_min.y) + span),
              float(double(world_min.z) + span)};
}

bool PoseCodecConfig::in_range(const Vec3& p) const {
  if (exact) return std::isfinite(p.x) && std::isfinite(p.y) && std::isfinite(p.z);
  const Vec3 hi = world_max();
  return p.x >= world_min.x && p.y >= world_min.y && p.z >= world_min.z && p.x <= hi.x &&
         p.y <= hi.y && p.z <= hi.z;
}

double PoseCodecConfig::position_error_bound() const {
  if (exact) return 0.0;
  // Per axis: half a step of rounding, plus the float rounding of the decoded coordinate
  // (half an ulp at the largest magnitude in range), plus a nanometre for the double maths.
  const Vec3 hi = world_max();
  const float m = std::max({std::abs(world_min.x), std::abs(world_min.y), std::abs(world_min.z),
                            std::abs(hi.x), std::abs(hi.y), std::abs(hi.z)});
  const double ulp = double(std::nextafter(m, std::numeric_limits<float>::infinity())) - double(m);
  return kSqrt3 * (0.5 * double(position_step) + 0.5 * ulp + 1e-9);
}

double PoseCodecConfig::rotation_error_bound() const {
  if (exact) return 0.0;
  // Each of the three sent components is off by at most s/2 (s the step), so the 3-vector by
  // |e| <= sqrt3 s / 2. Rebuilding the dropped component w = sqrt(1 - |v|^2) moves it by
  // |e.(v + v')| / (w + w'); since every sent component is at most w in magnitude, |v| <= sqrt3 w,
  // and the chord |q - q'| <= |e| sqrt(1 + 3 k^2) with k = 1 + 2 sqrt3 s covering v' vs v. The
  // rotation angle is 4 asin(chord / 2); 1e-6 rad covers the float output.
  const double s = rotation_step(rotation_bits);
  const double k = 1.0 + 2.0 * kSqrt3 * s;
  const double chord = 0.5 * kSqrt3 * s * std::sqrt(1.0 + 3.0 * k * k);
  return 4.0 * std::asin(std::min(1.0, 0.5 * chord)) + 1e-6;
}

unsigned PoseCodecConfig::absolute_pose_bits() const {
  if (exact) return 7 * 32;
  return 3u * position_bits + 2u + 3u * rotation_bits;
}

PoseCodecConfig default_codec() {
  return PoseCodecConfig{};
}

// ---- Quantise ---------------------------------------------------------------------------------

QuantisedPose quantise(const PoseCodecConfig& cfg, const Pose& pose) {
  QuantisedPose out;
  if (cfg.exact) {
    const float p[3] = {pose.p.x, pose.p.y, pose.p.z};
    for (int i = 0; i < 3; ++i)
      out.v[i] = std::bit_cast<std::uint32_t>(std::isfinite(p[i]) ? p[i] : 0.0f);
    const Quat& q = pose.q;
    const bool ok = std::isfinite(q.a) && std::isfinite(q.b) && std::isfinite(q.c) &&
                    std::isfinite(q.d) && (q.a != 0 || q.b != 0 || q.c != 0 || q.d != 0);
    const Quat u = ok ? q : Quat::identity();
    out.v[3] = std::bit_cast<std::uint32_t>(u.a);
    out.v[4] = std::bit_cast<std::uint32_t>(u.b);
    out.v[5] = std::bit_cast<std::uint32_t>(u.c);
    out.v[6] = std::bit_cast<std::uint32_t>(u.d);
    return out;
  }
  const double pmax = double(max_code(cfg.position_bits));
  const double step = double(cfg.position_step);
  const double p[3] = {pose.p.x, pose.p.y, pose.p.z};
  const double lo[3] = {cfg.world_min.x, cfg.world_min.y, cfg.world_min.z};
  for (int i = 0; i < 3; ++i) {
    double rel = (p[i] - lo[i]) / step;
    if (!(rel >= 0.0)) rel = 0.0;  // also NaN
    if (rel > pmax) rel = pmax;
    out.v[i] = static_cast<std::uint32_t>(std::llround(rel));
  }

  double q[4] = {pose.q.a, pose.q.b, pose.q.c, pose.q.d};
  const double n = std::sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
  if (!std::isfinite(n) || !(n > 1e-30)) {
    q[0] = 1;
    q[1] = q[2] = q[3] = 0;
  } else {
    for (double& c : q) c /= n;
  }
  unsigned largest = 0;
  for (unsigned i = 1; i < 4; ++i) {
    if (std::abs(q[i]) > std::abs(q[largest])) largest = i;
  }
  const double sign = q[largest] < 0 ? -1.0 : 1.0;  // q ~ -q: make the dropped one positive
  const double centre = double(rotation_centre(cfg.rotation_bits));
  const double inv_step = 1.0 / rotation_step(cfg.rotation_bits);
  out.v[3] = largest;
  unsigned k = 4;
  for (unsigned i = 0; i < 4; ++i) {
    if (i == largest) continue;
    const double u = std::clamp(std::round(sign * q[i] * inv_step), -centre, centre) + centre;
    out.v[k++] = static_cast<std::uint32_t>(u);
  }
  return out;
}

Pose dequantise(const PoseCodecConfig& cfg, const QuantisedPose& qp) {
  Pose out;
  if (cfg.exact) {
    out.p = Vec3{std::bit_cast<float>(qp.v[0]), std::bit_cast<float>(qp.v[1]),
                 std::bit_cast<float>(qp.v[2])};
    out.q = Quat{std::bit_cast<float>(qp.v[3]), std::bit_cast<float>(qp.v[4]),
                 std::bit_cast<float>(qp.v[5]), std::bit_cast<float>(qp.v[6])};
    return out;
  }
  const double step = double(cfg.position_step);
  out.p = Vec3{float(double(cfg.world_min.x) + double(qp.v[0]) * step),
               float(double(cfg.world_min.y) + double(qp.v[1]) * step),
               float(double(cfg.world_min.z) + double(qp.v[2]) * step)};

  const double s = rotation_step(cfg.rotation_bits);
  const double centre = double(rotation_centre(cfg.rotation_bits));
  double q[4];
  double sum = 0;
  const unsigned largest = qp.v[3] & 3u;
  unsigned k = 4;
  for (unsigned i = 0; i < 4; ++i) {
    if (i == largest) continue;
    q[i] = (double(qp.v[k++]) - centre) * s;
    sum += q[i] * q[i];
  }
  q[largest] = std::sqrt(std::max(0.0, 1.0 - sum));
  const double n = std::sqrt(sum + q[largest] * q[largest]);
  out.q = Quat{float(q[0] / n), float(q[1] / n), float(q[2] / n), float(q[3] / n)};
  return out;
}

// ---- Wire forms -------------------------------------------------------------------------------

namespace {

// Delta classes: 2 bits, then the zigzagged delta in W[class] bits; the last class is the
// absolute value instead (when the delta would not pay). Class 0 is "no change".
constexpr unsigned kPosDeltaBits[3] = {0, 6, 12};
constexpr unsigned kRotDeltaBits[3] = {0, 4, 8};

void write_component(BitWriter& w, std::uint32_t base, std::uint32_t v, unsigned abs_bits,
                     const unsigned (&widths)[3]) {
  const std::uint64_t z = zigzag(std::int64_t{v} - std::int64_t{base});
  for (unsigned c = 0; c < 3; ++c) {
    if (z < (std::uint64_t{1} << widths[c]) && widths[c] < abs_bits) {
      w.write(c, 2);
      w.write(z, widths[c]);
      return;
    }
  }
  w.write(3, 2);
  w.write(v, abs_bits);
}

bool read_component(BitReader& r, std::uint32_t base, unsigned abs_bits, std::uint32_t max_value,
                    const unsigned (&widths)[3], std::uint32_t& out) {
  const auto c = static_cast<unsigned>(r.read(2));
  if (c == 3) {
    out = static_cast<std::uint32_t>(r.read(abs_bits));
    return r.ok() && out <= max_value;
  }
  if (widths[c] >= abs_bits) return false;  // no encoder writes this class for this width
  const std::int64_t v = std::int64_t{base} + unzigzag(r.read(widths[c]));
  if (!r.ok() || v < 0 || v > std::int64_t{max_value}) return false;
  out = static_cast<std::uint32_t>(v);
  return true;
}

Result<QuantisedPose> read_exact(BitReader& r) {
  QuantisedPose q;
  for (auto& v : q.v) v = static_cast<std::uint32_t>(r.read(32));
  if (!r.ok()) return fail("pose: ran out of bits");
  for (int i = 0; i < 7; ++i) {
    if (!std::isfinite(std::bit_cast<float>(q.v[i]))) return fail("pose: a non-finite float");
  }
  const Pose p = dequantise(PoseCodecConfig{.exact = true}, q);
  if (p.q.a == 0 && p.q.b == 0 && p.q.c == 0 && p.q.d == 0) return fail("pose: zero quaternion");
  return q;
}

}  // namespace

void write_pose(BitWriter& w, const PoseCodecConfig& cfg, const QuantisedPose& q) {
  if (cfg.exact) {
    for (auto v : q.v) w.write(v, 32);
    return;
  }
  for (int i = 0; i < 3; ++i) w.write(q.v[i], cfg.position_bits);
  w.write(q.v[3], 2);
  for (int i = 4; i < 7; ++i) w.write(q.v[i], cfg.rotation_bits);
}

Result<QuantisedPose> read_pose(BitReader& r, const PoseCodecConfig& cfg) {
  if (cfg.exact) return read_exact(r);
  QuantisedPose q;
  for (int i = 0; i < 3; ++i) q.v[i] = static_cast<std::uint32_t>(r.read(cfg.position_bits));
  q.v[3] = static_cast<std::uint32_t>(r.read(2));
  for (int i = 4; i < 7; ++i) q.v[i] = static_cast<std::uint32_t>(r.read(cfg.rotation_bits));
  if (!r.ok()) return fail("pose: ran out of bits");
  for (int i = 4; i < 7; ++i) {
    if (q.v[i] > 2 * rotation_centre(cfg.rotation_bits)) {
      return fail("pose: rotation code 2^B - 1 is never written");
    }
  }
  return q;
}

void write_pose_delta(BitWriter& w, const PoseCodecConfig& cfg, const QuantisedPose& base,
                      const QuantisedPose& q) {
  if (cfg.exact) {
    write_pose(w, cfg, q);
    return;
  }
  const bool pos = q.v[0] != base.v[0] || q.v[1] != base.v[1] || q.v[2] != base.v[2];
  const bool rot =
      q.v[3] != base.v[3] || q.v[4] != base.v[4] || q.v[5] != base.v[5] || q.v[6] != base.v[6];
  w.write_bool(pos);
  w.write_bool(rot);
  if (pos) {
    for (int i = 0; i < 3; ++i)
      write_component(w, base.v[i], q.v[i], cfg.position_bits, kPosDeltaBits);
  }
  if (rot) {
    w.write(q.v[3], 2);
    if (q.v[3] == base.v[3]) {
      for (int i = 4; i < 7; ++i)
        write_component(w, base.v[i], q.v[i], cfg.rotation_bits, kRotDeltaBits);
    } else {
      for (int i = 4; i < 7; ++i) w.write(q.v[i], cfg.rotation_bits);
    }
  }
}

Result<QuantisedPose> read_pose_delta(BitReader& r, const PoseCodecConfig& cfg,
                                      const QuantisedPose& base) {
  if (cfg.exact) return read_exact(r);
  QuantisedPose q = base;
  const bool pos = r.read_bool();
  const bool rot = r.read_bool();
  if (!r.ok()) return fail("pose delta: ran out of bits");
  if (!pos && !rot) return fail("pose delta: neither position nor rotation changed");
  if (pos) {
    for (int i = 0; i < 3; ++i) {
      if (!read_component(r, base.v[i], cfg.position_bits, max_code(cfg.position_bits),
                          kPosDeltaBits, q.v[i])) {
        return fail(r.ok() ? "pose delta: position outside the quantisation range"
                           : "pose delta: ran out of bits");
      }
    }
  }
  if (rot) {
    const std::uint32_t rot_max = 2 * rotation_centre(cfg.rotation_bits);
    q.v[3] = static_cast<std::uint32_t>(r.read(2));
    if (q.v[3] == base.v[3]) {
      for (int i = 4; i < 7; ++i) {
        if (!read_component(r, base.v[i], cfg.rotation_bits, rot_max, kRotDeltaBits, q.v[i])) {
          return fail(r.ok() ? "pose delta: rotation component outside its range"
                             : "pose delta: ran out of bits");
        }
      }
    } else {
      for (int i = 4; i < 7; ++i) q.v[i] = static_cast<std::uint32_t>(r.read(cfg.rotation_bits));
    }
    if (!r.ok()) return fail("pose delta: ran out of bits");
    for (int i = 4; i < 7; ++i) {
      if (q.v[i] > rot_max) return fail("pose delta: rotation code 2^B - 1 is never written");
    }
  }
  // The encoder flags only what changed: a flagged part equal to the baseline is never written
  // (and re-encoding it would give the "nothing changed" record refused above; found fuzzing).
  const auto same = [&](int from, int to) {
    for (int i = from; i < to; ++i) {
      if (q.v[i] != base.v[i]) return false;
    }
    return true;
  };
  if (pos && same(0, 3))
    return fail("pose delta: position flagged as changed but equal to the baseline");
  if (rot && same(3, 7))
    return fail("pose delta: rotation flagged as changed but equal to the baseline");
  return q;
}

}  // namespace vw::net
