// The pose encoding: bit packing, measured error within the documented bounds, delta forms.
#include <cmath>
#include <cstdio>
#include <limits>
#include <numbers>
#include <random>
#include <vector>

#include <gtest/gtest.h>

#include "test_helpers.hpp"
#include "vw/net/pose_codec.hpp"

namespace {

using namespace vw::net;

// Rotation angle between two unit quaternions, in double, accurate near zero.
double angle_between_d(const vw::Quat& q1, const vw::Quat& q2) {
  const double a1 = q1.a, b1 = q1.b, c1 = q1.c, d1 = q1.d;
  const double a2 = q2.a, b2 = q2.b, c2 = q2.c, d2 = q2.d;
  const double n1 = std::sqrt(a1 * a1 + b1 * b1 + c1 * c1 + d1 * d1);
  const double n2 = std::sqrt(a2 * a2 + b2 * b2 + c2 * c2 + d2 * d2);
  // r = conj(q1) * q2
  const double w = (a1 * a2 + b1 * b2 + c1 * c2 + d1 * d2) / (n1 * n2);
  const double x = (a1 * b2 - b1 * a2 - c1 * d2 + d1 * c2) / (n1 * n2);
  const double y = (a1 * c2 + b1 * d2 - c1 * a2 - d1 * b2) / (n1 * n2);
  const double z = (a1 * d2 - b1 * c2 + c1 * b2 - d1 * a2) / (n1 * n2);
  return 2.0 * std::atan2(std::sqrt(x * x + y * y + z * z), std::abs(w));
}

double distance(const vw::Vec3& a, const vw::Vec3& b) {
  const double dx = double(a.x) - b.x, dy = double(a.y) - b.y, dz = double(a.z) - b.z;
  return std::sqrt(dx * dx + dy * dy + dz * dz);
}

TEST(ProtocolPoseCodec, BitsRoundTripAndBoundsCheck) {
  std::mt19937_64 rng(5);
  std::vector<std::pair<std::uint64_t, unsigned>> written;
  BitWriter w;
  for (int i = 0; i < 5000; ++i) {
    const unsigned bits = static_cast<unsigned>(rng() % 65);
    const std::uint64_t v = bits == 64 ? rng() : rng() & ((std::uint64_t{1} << bits) - 1);
    w.write(v, bits);
    written.emplace_back(v, bits);
  }
  const std::uint32_t eg[] = {0, 1, 2, 3, 7, 8, 1000, 0x7fffffffu, 0xffffffffu};
  for (auto v : eg) w.write_exp_golomb(v);
  BitReader r(w.bytes());
  for (const auto& [v, bits] : written) ASSERT_EQ(r.read(bits), v);
  for (auto v : eg) ASSERT_EQ(r.read_exp_golomb(), v);
  EXPECT_TRUE(r.ok());
  EXPECT_LT(r.bits_left(), 8u);
  EXPECT_EQ(r.read(8), 0u);  // past the end: 0 and failed, sticky
  EXPECT_FALSE(r.ok());
  EXPECT_EQ(r.read(1), 0u);
  EXPECT_FALSE(r.ok());

  const std::uint8_t zeros[8] = {};
  BitReader z(zeros);
  z.read_exp_golomb();  // 64 zero bits: more than 32 leading zeros
  EXPECT_FALSE(z.ok());

  BitWriter t;
  t.write(0xff, 8);
  t.write(0x7, 3);
  t.truncate(9);
  EXPECT_EQ(t.bit_count(), 9u);
  EXPECT_EQ(t.bytes().size(), 2u);
  EXPECT_EQ(t.bytes()[1], 1u);
}

TEST(ProtocolPoseCodec, DocumentedBounds) {
  const PoseCodecConfig cfg = default_codec();
  ASSERT_TRUE(cfg.validate());
  EXPECT_LE(cfg.position_error_bound(), 0.001);
  EXPECT_LE(cfg.rotation_error_bound(), vw::radians(0.05f));
  EXPECT_EQ(cfg.absolute_pose_bits(), 3u * 21 + 2 + 3 * 13);
  std::printf(
      "default codec: position bound %.4f mm, rotation bound %.5f deg, range %.3f m, "
      "%u bits per absolute pose\n",
      cfg.position_error_bound() * 1e3, cfg.rotation_error_bound() * 180.0 / std::numbers::pi,
      double(cfg.world_max().x) - double(cfg.world_min.x), cfg.absolute_pose_bits());
  // 12 bits would not meet 0.05 degrees: 13 is the smallest that does.
  PoseCodecConfig b12 = cfg;
  b12.rotation_bits = 12;
  EXPECT_GT(b12.rotation_error_bound(), vw::radians(0.05f));
}

TEST(ProtocolPoseCodec, MeasuredErrorWithinBoundsOver100kPoses) {
  const PoseCodecConfig cfg = default_codec();
  std::mt19937 rng(2024);
  std::uniform_real_distribution<float> pos(cfg.world_min.x, cfg.world_max().x);
  std::uniform_real_distribution<float> near(-20.0f, 20.0f);
  std::uniform_real_distribution<float> tiny(-1e-3f, 1e-3f);
  double worst_p = 0, worst_a = 0;
  for (int i = 0; i < 100000; ++i) {
    vw::Pose p;
    p.p =
        i % 2 ? vw::Vec3{pos(rng), pos(rng), pos(rng)} : vw::Vec3{near(rng), near(rng), near(rng)};
    switch (i % 5) {
      case 0:  // near 180 degrees: a ~ 0
        p.q = vw::normalize_fast(vw::Quat{tiny(rng), vwtest::random_vec(rng, 1).x,
                                          vwtest::random_vec(rng, 1).y,
                                          vwtest::random_vec(rng, 1).z});
        break;
      case 1: {  // near the smallest-three worst case, all components about 1/2
        const vw::Quat base{i % 3 ? 0.5f : -0.5f, 0.5f, i % 7 ? 0.5f : -0.5f, 0.5f};
        p.q = vw::normalize_fast(vw::Quat{base.a + tiny(rng) * 30, base.b + tiny(rng) * 30,
                                          base.c + tiny(rng) * 30, base.d + tiny(rng) * 30});
        break;
      }
      default:
        p.q = vwtest::random_quat(rng);
    }
    const QuantisedPose q = quantise(cfg, p);
    // q ~ -q: the same code.
    const vw::Pose flipped{-p.q, p.p};
    ASSERT_EQ(quantise(cfg, flipped), q) << i;
    const vw::Pose back = dequantise(cfg, q);
    ASSERT_NEAR(back.q.norm(), 1.0f, 1e-6f);
    worst_p = std::max(worst_p, distance(back.p, p.p));
    worst_a = std::max(worst_a, angle_between_d(back.q, p.q));
  }
  std::printf(
      "measured over 100k poses: position %.4f mm (bound %.4f), rotation %.5f deg (bound "
      "%.5f)\n",
      worst_p * 1e3, cfg.position_error_bound() * 1e3, worst_a * 180 / std::numbers::pi,
      cfg.rotation_error_bound() * 180 / std::numbers::pi);
  EXPECT_LE(worst_p, cfg.position_error_bound());
  EXPECT_LE(worst_a, cfg.rotation_error_bound());
  EXPECT_GT(worst_a, 0.3 * cfg.rotation_error_bound());  // the bound is not wildly loose
}

TEST(ProtocolPoseCodec, OtherBitDepthsStayWithinTheirBounds) {
  std::mt19937 rng(77);
  for (const unsigned bits : {6u, 9u, 11u, 16u}) {
    PoseCodecConfig cfg;
    cfg.rotation_bits = static_cast<std::uint8_t>(bits);
    cfg.position_bits = 16;
    cfg.position_step = 0.01f;
    cfg.world_min = {-300, -10, -300};
    ASSERT_TRUE(cfg.validate());
    double worst = 0, worst_p = 0;
    std::uniform_real_distribution<float> u(-300.0f, 300.0f);
    for (int i = 0; i < 20000; ++i) {
      const vw::Pose p{vwtest::random_quat(rng), {u(rng), 0.0f, u(rng)}};
      const vw::Pose back = dequantise(cfg, quantise(cfg, p));
      worst = std::max(worst, angle_between_d(back.q, p.q));
      worst_p = std::max(worst_p, distance(back.p, p.p));
    }
    EXPECT_LE(worst, cfg.rotation_error_bound()) << int(bits);
    EXPECT_LE(worst_p, cfg.position_error_bound()) << int(bits);
  }
}

TEST(ProtocolPoseCodec, ClampsAndSanitisesWithoutUB) {
  const PoseCodecConfig cfg = default_codec();
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const float inf = std::numeric_limits<float>::infinity();
  const vw::Pose bad{vw::Quat{nan, 0, 0, 0}, vw::Vec3{nan, inf, -inf}};
  const auto q = quantise(cfg, bad);
  const vw::Pose back = dequantise(cfg, q);
  EXPECT_EQ(back.q, vw::Quat::identity());  // exact: 0 is a code
  EXPECT_EQ(back.p.x, cfg.world_min.x);
  EXPECT_EQ(back.p.y, cfg.world_max().y);
  EXPECT_EQ(back.p.z, cfg.world_min.z);
  const auto zero = dequantise(cfg, quantise(cfg, vw::Pose{vw::Quat{0, 0, 0, 0}, {}}));
  EXPECT_EQ(zero.q, vw::Quat::identity());
  EXPECT_FALSE(cfg.in_range({1e4f, 0, 0}));
  EXPECT_TRUE(cfg.in_range({1, 2, 3}));
}

TEST(ProtocolPoseCodec, ExactModeIsBitExact) {
  PoseCodecConfig cfg;
  cfg.exact = true;
  std::mt19937 rng(3);
  BitWriter w;
  std::vector<vw::Pose> poses;
  for (int i = 0; i < 100; ++i) {
    poses.push_back(vwtest::random_pose(rng));
    write_pose(w, cfg, quantise(cfg, poses.back()));
  }
  EXPECT_EQ(w.bit_count(), 100u * 224);
  BitReader r(w.bytes());
  for (const auto& p : poses) {
    auto q = read_pose(r, cfg);
    ASSERT_TRUE(q);
    const vw::Pose back = dequantise(cfg, *q);
    EXPECT_EQ(back.q, p.q);
    EXPECT_EQ(back.p, p.p);
  }
  EXPECT_EQ(cfg.position_error_bound(), 0.0);
}

TEST(ProtocolPoseCodec, DeltaFormsRoundTrip) {
  const PoseCodecConfig cfg = default_codec();
  std::mt19937 rng(11);
  std::uniform_real_distribution<float> small(-0.02f, 0.02f);
  std::size_t delta_bits = 0, abs_bits = 0;
  for (int i = 0; i < 20000; ++i) {
    const vw::Pose a = vwtest::random_pose(rng);
    vw::Pose b = a;
    switch (i % 4) {
      case 0:
        b.p += vw::Vec3{small(rng), small(rng), small(rng)};
        break;
      case 1:
        b.q = vw::normalize_fast(vw::Quat{a.q.a + small(rng), a.q.b + small(rng), a.q.c, a.q.d});
        break;
      case 2:
        b = vwtest::random_pose(rng);
        break;
      default:
        b.p.x += small(rng);
        b.q = vw::normalize_fast(vw::Quat{a.q.a, a.q.b, a.q.c + small(rng) * 10, a.q.d});
    }
    const auto qa = quantise(cfg, a), qb = quantise(cfg, b);
    if (qa == qb) continue;
    BitWriter w;
    write_pose_delta(w, cfg, qa, qb);
    delta_bits += w.bit_count();
    abs_bits += cfg.absolute_pose_bits();
    BitReader r(w.bytes());
    auto back = read_pose_delta(r, cfg, qa);
    ASSERT_TRUE(back) << back.error().message;
    ASSERT_EQ(*back, qb);
    ASSERT_LT(r.bits_left(), 8u);
  }
  std::printf("delta form: %.1f%% of the absolute form's bits on this mix\n",
              100.0 * double(delta_bits) / double(abs_bits));
  EXPECT_LT(delta_bits, abs_bits);
}

TEST(ProtocolPoseCodec, RandomBitsNeverCrashTheReaders) {
  std::mt19937 rng(8);
  const PoseCodecConfig cfg = default_codec();
  PoseCodecConfig exact;
  exact.exact = true;
  const QuantisedPose base = quantise(cfg, vwtest::random_pose(rng));
  for (int i = 0; i < 5000; ++i) {
    std::vector<std::uint8_t> b(rng() % 40);
    for (auto& x : b) x = static_cast<std::uint8_t>(rng());
    BitReader r1(b), r2(b), r3(b);
    if (auto q = read_pose(r1, cfg)) {
      const auto p = dequantise(cfg, *q);
      EXPECT_TRUE(std::isfinite(p.q.a) && std::isfinite(p.p.x));
    }
    (void)read_pose_delta(r2, cfg, base);
    (void)read_pose(r3, exact);
  }
}

}  // namespace
