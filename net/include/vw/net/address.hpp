#pragma once
// A UDP source or destination as bytes: what the protocol core needs of an address (compare it,
// send to it), with no socket library in sight.

#include <array>
#include <cstdint>

namespace vw::net {

struct Address {
  std::array<std::uint8_t, 16> address{};  // IPv6, or IPv4-mapped
  std::uint16_t port = 0;
  bool operator==(const Address&) const = default;
};

}  // namespace vw::net
