#pragma once
// The bytes of the bus messages (schema/region.fbs): encoders, and one decoder that runs the
// FlatBuffers Verifier first, so a malformed or hostile message is an error, never a crash.

#include <cstdint>
#include <span>
#include <string>
#include <utility>
#include <variant>
#include <vector>

#include "vw/server/region/handoff.hpp"

namespace vw::server::region {

using IndexedBody = std::pair<std::uint32_t, BodyState>;

struct GhostBatch {
  std::uint32_t from = 0;
  std::uint64_t tick = 0;
  std::vector<IndexedBody> bodies;
};

// An avatar crossing: the asking region's request and the asked region's answer (node.cpp).
struct AvatarRequest {
  std::uint64_t id = 0;
  std::uint32_t from = 0, to = 0;
  std::uint64_t client_id = 0;
  std::string user;
  Pose head, left, right;
};
struct AvatarTicket {
  std::uint64_t id = 0;
  std::uint32_t from = 0, to = 0;
  std::uint64_t client_id = 0;
  std::string address, token, refused;
  std::string web_address;  // the issuer's HTTP listener (its /ws) for web clients; empty: none
};
using AvatarMessage = std::variant<AvatarRequest, AvatarTicket>;

// Who owns what now (schema/region.fbs): asked by a region starting, and by tests and tools.
struct OwnersQuery {
  std::uint64_t id = 0;
  std::uint32_t from = 0, to = 0;
  std::string reply;  // the subject to answer on; empty: the asker's handoff subject
};
struct OwnersAnswer {
  std::uint64_t id = 0;
  std::uint32_t from = 0, to = 0;
  std::vector<std::uint32_t> owned, believed_yours;
};

using BusPayload = std::variant<HandoffMessage, GhostBatch, AvatarRequest, AvatarTicket,
                                OwnersQuery, OwnersAnswer>;

inline constexpr std::size_t kMaxBusMessage = 1 << 20;  // bytes; larger ones are refused

std::vector<std::uint8_t> encode(const HandoffMessage& m);
std::vector<std::uint8_t> encode(const GhostBatch& g);
std::vector<std::uint8_t> encode(const AvatarRequest& m);
std::vector<std::uint8_t> encode(const AvatarTicket& m);
std::vector<std::uint8_t> encode(const OwnersQuery& m);
std::vector<std::uint8_t> encode(const OwnersAnswer& m);
Result<BusPayload> decode(std::span<const std::uint8_t> bytes);

// Subjects: what region `name` listens on.
std::string handoff_subject(const std::string& region);
std::string ghost_subject(const std::string& region);

}  // namespace vw::server::region
