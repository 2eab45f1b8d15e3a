#pragma once
// Ids, not pointers, across module lines: a slot index and a generation, packed into 64 bits.
// Zero is the null id. A removed model's slot is reused with the next generation, so a stale
// id is detected at the API edge instead of silently naming another model.

#include <cstdint>

namespace vw {

struct ModelId {
  std::uint32_t index = 0;       // slot + 1; 0 means null
  std::uint32_t generation = 0;  // bumped each time the slot is reused

  bool is_null() const { return index == 0; }
  std::uint32_t slot() const { return index - 1; }
  std::uint64_t pack() const { return (std::uint64_t{generation} << 32) | index; }
  static ModelId unpack(std::uint64_t v) {
    return {static_cast<std::uint32_t>(v & 0xffffffffu), static_cast<std::uint32_t>(v >> 32)};
  }
  bool operator==(const ModelId&) const = default;
  auto operator<=>(const ModelId&) const = default;
};
static_assert(sizeof(ModelId) == 8);

// Meshes are shared by the models that use them and live as long as the world.
struct MeshId {
  std::uint32_t index = 0;  // slot + 1; 0 means null
  bool is_null() const { return index == 0; }
  std::uint32_t slot() const { return index - 1; }
  bool operator==(const MeshId&) const = default;
};

}  // namespace vw
