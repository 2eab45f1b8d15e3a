// Free rigid-body rotation against Euler's equations: the angular momentum of a free body is
// constant as a vector, its rotational energy never grows, and a spin about the intermediate
// principal axis is unstable (the Dzhanibekov flip) while spins about the major and minor axes
// are stable. Boxes, so the inertia tensor is known in closed form.
#include <cmath>

#include <gtest/gtest.h>
#include <glm/geometric.hpp>

#include "physics_helpers.hpp"
#include "vw/geometry/quaternion.hpp"
#include "vw/geometry/rotation.hpp"

namespace {

using namespace vw;
using physics_test::add_model;
using physics_test::box_mesh;

constexpr Vec3 kHalf{0.05f, 0.1f, 0.2f};  // major axis x, intermediate y, minor z

// Principal moments of a solid box about its centre: m/3 (b^2 + c^2) for half extents b, c.
Vec3 box_moments(float mass, Vec3 h) {
  return mass / 3.0f * Vec3(h.y * h.y + h.z * h.z, h.x * h.x + h.z * h.z, h.x * h.x + h.y * h.y);
}

struct FreeBox {
  World w{WorldDef{.gravity = Vec3(0.0f)}};
  ModelId id;
  Vec3 moments{0.0f};

  FreeBox(const Quat& q, const Vec3& spin) {
    id = add_model(w, "box", box_mesh(w, kHalf, "box"), Pose{q, Vec3(0, 5, 0)}, ModelKind::Dynamic);
    EXPECT_TRUE(w.set_velocity(id, Vec3(0.0f), spin).has_value());
    moments = box_moments(w.info(id)->mass, kHalf);
  }
  // World-frame angular momentum and rotational energy from the reported pose and spin.
  Vec3 momentum() const {
    const auto i = *w.info(id);
    const Mat3 r = to_matrix(i.pose.q);
    const Vec3 wb = glm::transpose(r) * i.angular_velocity;
    return r * (moments * wb);
  }
  double energy() const {
    const auto i = *w.info(id);
    const Vec3 wb = glm::transpose(to_matrix(i.pose.q)) * i.angular_velocity;
    return 0.5 * glm::dot(wb, moments * wb);
  }
  Vec3 axis(int k) const { return to_matrix(w.info(id)->pose.q)[k]; }
};

TEST(PhysicsSpin, FreeAsymmetricBoxConservesAngularMomentumAsAVector) {
  for (float hz : {30.0f, 60.0f, 90.0f}) {
    for (float speed : {2.0f, 10.0f, 40.0f}) {
      const Quat q = normalize_fast(Quat{0.9f, 0.2f, -0.3f, 0.25f});
      FreeBox box(q, speed * glm::normalize(Vec3(0.6f, -0.5f, 0.62f)));
      const Vec3 l0 = box.momentum();
      const double e0 = box.energy();
      double e_prev = e0;
      float worst = 0;
      const int steps = static_cast<int>(3.0f * hz);  // 3 s
      for (int i = 0; i < steps; ++i) {
        box.w.step(1.0f / hz);
        worst = std::max(worst, glm::length(box.momentum() - l0) / glm::length(l0));
        const double e = box.energy();
        ASSERT_LE(e, e_prev * (1 + 1e-5)) << hz << " Hz, " << speed << " rad/s, step " << i;
        e_prev = e;
      }
      EXPECT_LT(worst, 2e-3f) << hz << " Hz, " << speed << " rad/s: |L - L0| / |L0|";
      // Not frozen either: the spin about the body axes changes (the body tumbles).
      EXPECT_GT(box.energy(), 0.5 * e0) << hz << " Hz, " << speed << " rad/s";
    }
  }
}

TEST(PhysicsSpin, IntermediateAxisFlipsMajorAndMinorAxesDoNot) {
  for (float hz : {30.0f, 60.0f, 90.0f}) {
    for (int axis = 0; axis < 3; ++axis) {
      for (float speed : {6.0f, 12.0f}) {
        Vec3 spin(0.002f * speed);  // a small wobble off the axis
        spin[axis] = speed;
        FreeBox box(Quat::identity(), spin);
        float lowest = 1;
        for (int i = 0; i < static_cast<int>(4.0f * hz); ++i) {
          box.w.step(1.0f / hz);
          lowest = std::min(lowest, box.axis(axis)[axis]);
        }
        if (axis == 1) {
          EXPECT_LT(lowest, -0.9f) << hz << " Hz, " << speed << " rad/s: no flip";
        } else {
          EXPECT_GT(lowest, 0.98f) << hz << " Hz, axis " << axis << ", " << speed << " rad/s";
        }
      }
    }
  }
}

}  // namespace
