#pragma once
// The handoff engine on the bus: what arrives on this region's subjects goes to the engine (a
// message that does not decode is dropped, logged and counted), what the engine sends goes to
// the addressee's subject, and border ghosts are published to the neighbours they are near.
// Called from the tick thread only.

#include <cstdint>
#include <map>
#include <set>
#include <span>
#include <vector>

#include "vw/server/region/bus.hpp"
#include "vw/server/region/handoff.hpp"
#include "vw/server/region/region_map.hpp"
#include "vw/server/region/wire.hpp"

namespace vw::server::region {

struct LinkCounters {
  std::uint64_t malformed = 0;       // bus messages that did not decode
  std::uint64_t publish_failed = 0;  // sends the bus refused (it retries by itself after)
  std::uint64_t ghosts_sent = 0, ghosts_received = 0;  // bodies, not messages
};

class HandoffLink {
 public:
  HandoffLink(Bus& bus, const RegionMap& map, std::uint32_t self);
  Result<void> start();  // subscribes to this region's handoff and ghost subjects

  // Feeds the engine what has arrived (ghost batches into `ghosts`, avatar crossings addressed
  // to this region into `avatars`, or dropped when it is null), then sends its outbox.
  void pump(HandoffEngine& engine, double now, std::vector<GhostBatch>& ghosts,
            std::vector<AvatarMessage>* avatars = nullptr);
  // An avatar request or ticket to region m.to.
  void send_avatar(const AvatarMessage& m);
  // Publishes each owned body within the margin of a neighbour to that neighbour, one batch
  // per neighbour: every tick while it is awake, once as it falls asleep, then only every
  // kSleepingGhostRefresh seconds (`now`) until it wakes. A body that leaves the margin awake
  // is sent on to that neighbour until it falls asleep (and that last state once). Every other
  // awake owned body goes to every neighbour too, every kFarGhostInterval seconds, and its
  // resting state once as it falls asleep, so that the neighbours' clients see it move.
  void publish_ghosts(std::uint64_t tick, std::span<const IndexedBody> owned, double now);

  const LinkCounters& counters() const { return counters_; }

 private:
  void answer_owners(const HandoffEngine& engine, const OwnersQuery& q);
  void send(std::string_view subject, const std::vector<std::uint8_t>& bytes);

  Bus& bus_;
  const RegionMap& map_;
  std::uint32_t self_;
  LinkCounters counters_;
  // By (neighbour, model): when a sleeping state was last sent there (awake: absent).
  std::map<std::pair<std::size_t, std::uint32_t>, double> asleep_sent_;
  // (model, neighbour): owned bodies that were in that neighbour's margin and have not slept
  // since; they are sent there until they do.
  std::set<std::pair<std::uint32_t, std::size_t>> following_;
  std::vector<std::size_t> neighbours_;  // regions within the margin of ours
  // By (neighbour, model): when a body far from that neighbour was last sent there awake
  // (absent: asleep, and its resting state sent, or never awake).
  std::map<std::pair<std::size_t, std::uint32_t>, double> far_sent_;
};

// s between re-sends of a sleeping border body's (unchanged) state to a neighbour.
inline constexpr double kSleepingGhostRefresh = 1.0;
// s between states of an awake body far from a neighbour's border (4 Hz) sent to it: the
// neighbour's step carries its copy on from each one.
inline constexpr double kFarGhostInterval = 0.25;

// Reply subjects of tools and tests asking regions who owns what (OwnersQuery.reply).
inline constexpr const char* kOwnersReplyPrefix = "vw.owners.";

// Asks each region of `ask` (indices in the map) which models it owns now and waits up to
// `timeout` seconds for their answers (those that came). `self`: the asker's region index, or
// one past the map's regions for a tool, which then names a `reply` subject it subscribed to
// (kOwnersReplyPrefix...); a region asks with its own handoff subject (it drains every other
// message there meanwhile: the senders re-send them).
Result<std::vector<OwnersAnswer>> owners_now(Bus& bus, const RegionMap& map, std::uint32_t self,
                                             const std::vector<std::uint32_t>& ask, double timeout,
                                             const std::string& reply = {});

}  // namespace vw::server::region
