#pragma once
// The handoff of bodies between regions, as pure logic: messages in, messages out, time handed
// in; no sockets, no World. One HandoffEngine per region server.
//
// A model is named by its index in the world's list of movable models (every region loads the
// same world, so the indices agree). When an owned model's centre leaves this region's box:
//
//   owner A                                      neighbour B
//   Offer(id, state) ------------------------->  checks it (B's box, A the owner B knows);
//     A goes on simulating the body              Accept(id)  (B holds the state, owns nothing)
//     (and sending its ghosts)                   B's proxy follows A's ghosts
//                    <-------------------------
//   Release(id, A's state now): A stops owning -> B owns it, going on from its proxy (which
//                                                    followed A's ghosts up to the Release), or
//                                                    from the Release's state: Done(id)
//                    <-------------------------
//   Done: A forgets the handoff
//
// So a body that crosses does not stop at the border nor step back: A simulates it until it
// lets it go, and B goes on from where A's last ghost put it.
// At most one region owns a model at any time: A owns it until Accept, B from Release; between
// them the model is "in transit" in A's Release, re-sent until Done, never given up, so a lost
// message delays a handoff and cannot lose a model. Every message is idempotent by handoff id
// (a repeat gets the same answer again). A neighbour that does not answer within `hold_after`
// leaves the body frozen where it then is, just past the border, offered again every `retry`
// seconds until it can go (a failure is counted and logged once after `fail_after`). A message that
// does not fit (wrong addressee, unknown model, a sender that does not own the model, a centre
// outside B's box, a non-finite state, a Release never accepted) is refused, logged and counted,
// and changes nothing.

#include <cstdint>
#include <map>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "vw/geometry/pose.hpp"
#include "vw/geometry/types.hpp"
#include "vw/server/region/region_map.hpp"

namespace vw::server::region {

// The whole dynamic state a body carries across a border.
struct BodyState {
  Pose pose;
  Vec3 linear{0.0f}, angular{0.0f};
  bool sleeping = false;
};

enum class HandoffKind : std::uint8_t { Offer, Accept, Release, Done, Refuse };
const char* to_string(HandoffKind k);

struct HandoffMessage {
  HandoffKind kind = HandoffKind::Offer;
  std::uint64_t id = 0;  // unique per handoff: (sender's region index + 1) << 48 | sequence
  std::uint32_t from = 0, to = 0;  // region indices in the map
  std::uint32_t model = 0;         // index among the world's movable models
  BodyState state;                 // Offer and Release
  std::string reason;              // Refuse
};

struct HandoffConfig {
  double retry = 0.1;  // s between re-sends of an unanswered Offer or Release
  // s an offered body goes on moving before it is held where it is until the neighbour answers
  // (a few bus round trips of a loaded server: at 5 m/s it waits 1.25 m past the border)
  double hold_after = 0.25;
  double fail_after = 2.0;     // s without Accept before the handoff counts as failed (logged)
  double refused_wait = 1.0;   // s before a refused model is offered again
  double forget_after = 30.0;  // s a finished or abandoned handoff is remembered (repeats)
};

struct HandoffCounters {
  std::uint64_t out = 0;              // handoffs completed from here (Done received)
  std::uint64_t in = 0;               // models adopted here (Release received)
  std::uint64_t failed = 0;           // offers unanswered after fail_after
  std::uint64_t refused = 0;          // peer messages refused here
  std::uint64_t refused_by_peer = 0;  // our offers refused by the neighbour
};

// What the server does with its World after a call (pull after each call, cleared by it).
struct HandoffEvents {
  std::vector<std::uint32_t> frozen;    // offered, unanswered for hold_after: hold it still
  std::vector<std::uint32_t> thawed;    // a frozen one's offer refused: simulate it again
  std::vector<std::uint32_t> released;  // no longer ours (B's ghost from now on)
  std::vector<std::pair<std::uint32_t, BodyState>> adopted;  // ours from this state
};

class HandoffEngine {
 public:
  // `owners[m]`: the region owning movable model m at start (owner_of its centre), the same in
  // every region.
  HandoffEngine(const RegionMap& map, std::uint32_t self, std::vector<std::uint32_t> owners,
                HandoffConfig config = {});

  // Each tick: the states of the models this region owns. Starts an Offer for each whose centre
  // lies in another region; keeps an offered one's state (what its Release carries) up to date
  // until it is frozen; re-sends what is due.
  void tick(double now, std::span<const std::pair<std::uint32_t, BodyState>> owned);
  void receive(double now, const HandoffMessage& m);
  // Another region says it owns `model` (its border ghosts): who B expects an Offer from.
  void note_owner(std::uint32_t model, std::uint32_t region);

  std::vector<HandoffMessage> take_outbox();
  HandoffEvents take_events();

  bool owns(std::uint32_t model) const;        // simulating or offering it
  bool frozen(std::uint32_t model) const;      // offered, unanswered, held where it is
  bool in_transit(std::uint32_t model) const;  // released by us, Done not yet received
  std::size_t owned_count() const;
  // What this region answers an OwnersQuery with (wire.hpp): the models it owns or has in
  // transit (they come back here if refused), and those it believes `region` owns.
  std::vector<std::uint32_t> claimed() const;
  std::vector<std::uint32_t> believed_owned_by(std::uint32_t region) const;
  std::uint32_t believed_owner(std::uint32_t model) const { return owners_.at(model); }
  const HandoffCounters& counters() const { return counters_; }
  std::size_t pending() const { return outgoing_.size() + incoming_.size(); }

 private:
  struct Outgoing {
    std::uint64_t id;
    std::uint32_t to;
    BodyState state;
    bool released = false;
    bool held = false;  // frozen: unanswered for hold_after
    bool failure_counted = false;
    double started, last_sent;
  };
  struct Incoming {
    std::uint32_t from, model;
    BodyState state;
    bool adopted = false;
    double at;
  };
  void send(HandoffKind kind, std::uint64_t id, std::uint32_t to, std::uint32_t model,
            const BodyState& state, std::string reason = {});
  void refuse(const HandoffMessage& m, const std::string& why);
  void on_offer(double now, const HandoffMessage& m);
  void on_accept(double now, const HandoffMessage& m);
  void on_release(double now, const HandoffMessage& m);
  void on_done(double now, const HandoffMessage& m);
  void on_refuse(double now, const HandoffMessage& m);
  void forget_old(double now);

  const RegionMap& map_;
  std::uint32_t self_;
  HandoffConfig config_;
  std::vector<std::uint32_t> owners_;              // believed owner of every model (ours exact)
  std::vector<std::uint8_t> mine_;                 // 1: owned here (simulating or offering)
  std::map<std::uint32_t, Outgoing> outgoing_;     // by model
  std::map<std::uint64_t, Incoming> incoming_;     // by handoff id
  std::map<std::uint64_t, double> finished_;       // handoff ids done here, and when
  std::map<std::uint32_t, double> refused_until_;  // by model
  std::uint64_t sequence_ = 0;
  std::vector<HandoffMessage> outbox_;
  HandoffEvents events_;
  HandoffCounters counters_;
};

// Finite, unit rotation, finite vectors: what a peer's state must be before it touches a World.
bool valid_state(const BodyState& s);

}  // namespace vw::server::region
