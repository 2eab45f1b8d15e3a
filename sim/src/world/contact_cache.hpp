#pragma once
// What the contact solver remembers from one step to the next: the impulses of each contact
// feature (to warm-start the solver), the set of touching pairs (for begin/end events) and the
// convex pairs' manifolds (reused while the pair barely moves). Part of the snapshot, so that a
// restored world continues bit-identically.

#include <cstdint>
#include <cstring>
#include <vector>

#include "vw/geometry/pose.hpp"
#include "vw/geometry/types.hpp"

namespace vw {

struct FeatureKey {
  std::uint64_t pair = 0;     // (slot a << 32) | slot b, a < b (b may be a stationary model)
  std::uint32_t feature = 0;  // which point of which side
  bool operator==(const FeatureKey&) const = default;
  auto operator<=>(const FeatureKey&) const = default;
};

struct CachedImpulse {
  FeatureKey key;
  float normal = 0;
  Vec3 tangent{0.0f};  // friction impulse as a world vector: tangent axes change per step
};

// A convex pair's manifold points as the narrow phase found them (at most four, after
// reduction), each in its bodies' frames, and the relative pose they were found at (Bullet's
// persistent manifold, Jolt's body pair cache): while B has moved less than a millimetre
// relative to A since then, the points are re-posed instead of found again.
struct CachedManifold {
  struct Point {
    Vec3 on_a, on_b;  // A's and B's model frames
    Vec3 n;           // from A to B, in the model frame of the body whose face gave it
    std::uint32_t feature = 0;
    std::uint32_t n_in_b = 0;  // 1: n is in B's frame, 0: in A's
  };
  std::uint64_t pair = 0;  // pair_key(slot a, slot b), a < b
  Pose b_in_a;             // B's model frame in A's when the points were found
  float limit = 0;         // the speculative reach they were found within
  std::uint32_t count = 0;
  Point points[4];
};

// A convex body's contacts with the stationary geometry, kept like CachedManifold: each point
// on the body in its frame, its point on the geometry and its normal in the world.
struct CachedStatic {
  struct Point {
    Vec3 on_body, on_static, n;  // the body's frame; world; world, from the body into the geometry
    std::uint32_t feature = 0;
    std::uint32_t slot = 0;  // the stationary model
  };
  static constexpr std::uint32_t kMaxPoints = 12;
  std::uint32_t body = 0;  // slot
  std::uint32_t count = 0;
  Pose pose;        // the body's pose when the points were found
  float limit = 0;  // the speculative reach they were found within
  Point points[kMaxPoints];
};

struct ContactCache {
  std::vector<CachedImpulse> impulses;    // sorted by key
  std::vector<std::uint64_t> touching;    // sorted pair keys
  std::vector<CachedManifold> manifolds;  // sorted by pair
  std::vector<CachedStatic> statics;      // sorted by body; cleared when stationary models change

  void save(std::vector<std::uint8_t>& out) const {
    auto put = [&out](const void* p, std::size_t n) {
      const auto* b = static_cast<const std::uint8_t*>(p);
      out.insert(out.end(), b, b + n);
    };
    const auto ni = static_cast<std::uint64_t>(impulses.size());
    const auto nt = static_cast<std::uint64_t>(touching.size());
    const auto nm = static_cast<std::uint64_t>(manifolds.size());
    const auto ns = static_cast<std::uint64_t>(statics.size());
    put(&ni, sizeof ni);
    if (ni) put(impulses.data(), impulses.size() * sizeof(CachedImpulse));
    put(&nt, sizeof nt);
    if (nt) put(touching.data(), touching.size() * sizeof(std::uint64_t));
    put(&nm, sizeof nm);
    if (nm) put(manifolds.data(), manifolds.size() * sizeof(CachedManifold));
    put(&ns, sizeof ns);
    if (ns) put(statics.data(), statics.size() * sizeof(CachedStatic));
  }

  bool load(const std::vector<std::uint8_t>& in, std::size_t at) {
    auto get = [&](void* p, std::size_t n) {
      if (at + n > in.size()) return false;
      std::memcpy(p, in.data() + at, n);
      at += n;
      return true;
    };
    std::uint64_t ni = 0, nt = 0, nm = 0, ns = 0;
    if (!get(&ni, sizeof ni) || ni > in.size() / sizeof(CachedImpulse)) return false;
    impulses.resize(ni);
    if (ni && !get(impulses.data(), ni * sizeof(CachedImpulse))) return false;
    if (!get(&nt, sizeof nt) || nt > in.size() / sizeof(std::uint64_t)) return false;
    touching.resize(nt);
    if (nt && !get(touching.data(), nt * sizeof(std::uint64_t))) return false;
    if (!get(&nm, sizeof nm) || nm > in.size() / sizeof(CachedManifold)) return false;
    manifolds.resize(nm);
    if (nm && !get(manifolds.data(), nm * sizeof(CachedManifold))) return false;
    for (const CachedManifold& m : manifolds) {
      if (m.count > 4) return false;
    }
    if (!get(&ns, sizeof ns) || ns > in.size() / sizeof(CachedStatic)) return false;
    statics.resize(ns);
    if (ns && !get(statics.data(), ns * sizeof(CachedStatic))) return false;
    for (const CachedStatic& s : statics) {
      if (s.count > CachedStatic::kMaxPoints) return false;
    }
    return at == in.size();
  }
};

}  // namespace vw
