#pragma once
// What the contact solver remembers from one step to the next: the impulses of each contact
// feature (to warm-start the solver) and the set of touching pairs (for begin/end events).
// Part of the snapshot, so that a restored world continues bit-identically.

#include <cstdint>
#include <cstring>
#include <vector>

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

struct ContactCache {
  std::vector<CachedImpulse> impulses;  // sorted by key
  std::vector<std::uint64_t> touching;  // sorted pair keys

  void save(std::vector<std::uint8_t>& out) const {
    auto put = [&out](const void* p, std::size_t n) {
      const auto* b = static_cast<const std::uint8_t*>(p);
      out.insert(out.end(), b, b + n);
    };
    const auto ni = static_cast<std::uint64_t>(impulses.size());
    const auto nt = static_cast<std::uint64_t>(touching.size());
    put(&ni, sizeof ni);
    if (ni) put(impulses.data(), impulses.size() * sizeof(CachedImpulse));
    put(&nt, sizeof nt);
    if (nt) put(touching.data(), touching.size() * sizeof(std::uint64_t));
  }

  bool load(const std::vector<std::uint8_t>& in, std::size_t at) {
    auto get = [&](void* p, std::size_t n) {
      if (at + n > in.size()) return false;
      std::memcpy(p, in.data() + at, n);
      at += n;
      return true;
    };
    std::uint64_t ni = 0, nt = 0;
    if (!get(&ni, sizeof ni) || ni > in.size() / sizeof(CachedImpulse)) return false;
    impulses.resize(ni);
    if (ni && !get(impulses.data(), ni * sizeof(CachedImpulse))) return false;
    if (!get(&nt, sizeof nt) || nt > in.size() / sizeof(std::uint64_t)) return false;
    touching.resize(nt);
    if (nt && !get(touching.data(), nt * sizeof(std::uint64_t))) return false;
    return at == in.size();
  }
};

}  // namespace vw
