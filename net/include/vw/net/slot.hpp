#pragma once
// One client's protocol state on the server, the mirror of the client's ClientSession: bytes and
// time in, validated messages out (yojimbo's connection per slot). No sockets, no clocks: `now`
// is handed in (seconds), and what goes out is written to a SlotSink.
//
//   vw::net::ServerSlot slot(budget, counters, sink, now);
//   auto m = slot.on_frame(frame, {now, received_at, tick});   // or on_datagram(bytes, from, t)
//   if (m.ack) sender.acknowledge(m.ack);
//   if (m.envelope) ...world logic: Hello -> accept(), Input, Command, MeshRequest...
//   if (slot.closed()) ...forget it (slot.close_reason() says why)
//
// What the slot settles itself: sealed frames and datagrams (FrameOpener, replay window), the
// handshake (Hello -> Accept: connect token or X25519), envelope verification and each message's
// semantic checks, the channel a message may use, rate limits, address validation (Challenge)
// and the amplification credit, Ping (Pong), acks and timeouts. Every refusal sends one
// Error{code} and closes, counted by code.

#include <array>
#include <cstdint>
#include <functional>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <unordered_map>
#include <vector>

#include "vw/net/address.hpp"
#include "vw/net/budget.hpp"
#include "vw/net/channel.hpp"
#include "vw/net/connection.hpp"
#include "vw/net/datagram.hpp"
#include "vw/net/frames.hpp"
#include "vw/net/token.hpp"

namespace vw::net {

// Counters shared by every slot of one server (ServerCore's counters extend them).
struct SlotCounters {
  std::uint64_t frames_in = 0;
  std::uint64_t datagrams_in = 0;
  std::array<std::uint64_t, kDatagramFaultCount> datagram_faults{};  // by DatagramFault
  std::uint64_t inputs = 0;
  std::uint64_t inputs_stale = 0;         // older sequence than one already seen
  std::uint64_t inputs_rate_limited = 0;  // over the Input rate: dropped
  std::uint64_t input_flood_errors = 0;  // Error{RateLimited} sent for them, 1/s per client at most
  std::uint64_t commands = 0;
  std::uint64_t dropped = 0;  // by the server, with an Error
  std::array<std::uint64_t, std::size_t(proto::ErrorCode::MAX) + 1>
      dropped_by_code{};                 // by proto::ErrorCode
  std::uint64_t unknown_messages = 0;    // newer message types, ignored
  std::uint64_t wrong_channel = 0;       // a TCP-only message by UDP (or the reverse): ignored
  std::uint64_t frames_unauthentic = 0;  // sealed frames that failed to open: dropped
  std::array<std::uint64_t, 6> tokens_refused{};  // by TokenFault
  std::uint64_t challenges_sent = 0, challenges_failed = 0, addresses_validated = 0;
  std::uint64_t amplification_limited = 0;  // datagrams not sent: a limited stream's credit
};

// Where a slot's bytes go: the server's transport, or a test's simulated network.
class SlotSink {
 public:
  virtual ~SlotSink() = default;
  virtual void send_frame(std::vector<std::uint8_t> frame) = 0;  // reliable, in order
  virtual void send_datagram(const Address& to, std::vector<std::uint8_t> datagram) = 0;
  virtual void close() = 0;  // after what was sent before (an Error or Bye arrives first)
};

// The time of one input: now, when the bytes arrived (for Pong's hold time), the world's tick.
struct SlotTime {
  double now = 0;
  double received_at = -1;  // < 0: now
  std::uint32_t tick = 0;
};

// What a slot passes to the world: a validated client message, and/or a newly acked tick.
struct SlotMessage {
  const proto::Envelope* envelope = nullptr;  // null: nothing for the world; valid until the next
                                              // call to the slot
  proto::Message type = proto::Message::NONE;
  bool udp = false;
  std::uint32_t ack = 0;  // a tick acknowledged by this message (Ack or Input.ack_tick), or 0
  explicit operator bool() const { return envelope != nullptr; }
};

// The server's side of a handshake: who may join, and what is taken already.
struct SlotHandshake {
  const AuthKey* auth_key = nullptr;          // closed server: connect tokens sealed with it
  std::span<const std::string> server_names;  // "HOST:PORT" a token may name
  std::uint64_t wall_unix = 0;                // for token expiry
  // Connect tokens used once already (token id -> expiry, Unix s); accept() adds to it.
  std::unordered_map<std::string, std::uint64_t>* used_tokens = nullptr;
  std::function<bool(std::uint64_t)> id_taken;  // a client id already connected
  bool udp = true;  // the server streams by UDP (false: TCP only for everyone)
};

struct SlotClose {
  proto::ErrorCode code = proto::ErrorCode::None;  // None: closed by the peer or the server
  std::string reason;
  bool by_peer = false;
  bool was_active = false;  // it had been welcomed (activate())
};

class ServerSlot {
 public:
  enum class State : std::uint8_t { AwaitHello, Active, Closed };

  ServerSlot(const ClientBudget& budget, SlotCounters& counters, SlotSink& sink, double now);
  ServerSlot(const ServerSlot&) = delete;
  ServerSlot& operator=(const ServerSlot&) = delete;

  // ---- in ----
  // One TCP frame as FrameReader::pop() gives it (sealed after Accept).
  SlotMessage on_frame(std::span<const std::uint8_t> frame, const SlotTime& t);
  // One datagram already routed to this slot by its client id (peek_client_id), from `from`.
  SlotMessage on_datagram(std::span<const std::uint8_t> datagram, const Address& from,
                          const SlotTime& t);
  // Hello passed on_frame (version and fields checked); the world has room: check the token or
  // agree keys, send Accept, seal from now on. False when refused (the slot is closed).
  bool accept(const proto::Hello& hello, const SlotHandshake& h);
  // Welcome went out: the slot is Active (timeouts, acks, the UDP stream).
  void activate();
  // Timeouts at `now`: refused with Timeout (the slot is closed).
  void advance(double now);

  // ---- out ----
  // One frame for the client (sealed after Accept), or an error when it exceeds max_frame_bytes.
  Result<std::vector<std::uint8_t>> frame(std::span<const std::uint8_t> envelope,
                                          std::size_t max_frame_bytes = kMaxFrameBytes);
  // frame() to the sink (nothing once closed); a framing error sends nothing.
  Result<void> send(std::span<const std::uint8_t> envelope,
                    std::size_t max_frame_bytes = kMaxFrameBytes);
  // One sealed datagram to the validated address, within the amplification credit while the
  // client does not ack at `now`. False when not sent (no address, no credit, closed).
  Result<bool> send_datagram(std::span<const std::uint8_t> envelope, double now);
  // Whether a snapshot may go out now: TCP only, or a validated address that acks; a stream that
  // does not ack gets one every unacked_snapshot_interval (the floor), then times out.
  bool stream_open(double now);
  // Error{code} (fatal), then close; counted by code. Nothing happens once closed.
  void refuse(proto::ErrorCode code, std::string reason);
  // Bye{reason} (the server is going away), then close.
  void bye(std::string_view reason);
  // The transport closed (peer gone, or a transport limit: then refuse()).
  void closed_by_peer(std::string reason);

  // ---- state ----
  State state() const { return state_; }
  bool closed() const { return state_ == State::Closed; }
  bool active() const { return state_ == State::Active; }
  const SlotClose& close_reason() const { return close_; }
  std::uint64_t client_id() const { return client_id_; }
  const std::string& name() const { return name_; }  // Hello.client_name, or the token's user
  bool sealed() const { return sealed_; }
  bool tcp_only() const { return tcp_only_; }
  const std::optional<Address>& udp_address() const { return udp_; }  // validated
  std::uint32_t newest_ack() const { return newest_ack_; }
  std::uint32_t input_sequence() const { return input_sequence_; }  // the newest Input passed on
  bool acking(double now) const;  // an Ack within ack_grace (or the stream has just started)
  const ClientBudget& budget() const { return budget_; }

 private:
  SlotMessage message(std::span<const std::uint8_t> payload, bool udp, const Address* from,
                      const SlotTime& t);
  void answer_ping(const proto::Ping& m, bool udp, const SlotTime& t);
  std::uint32_t on_ack(std::uint32_t tick, double now);
  void challenge(const Address& from, std::size_t bytes_in, double now);
  bool on_challenge_response(const proto::ChallengeResponse& m, const Address& from, double now);
  void finish(SlotClose why);

  ClientBudget budget_;
  SlotCounters& counters_;
  SlotSink& sink_;
  State state_ = State::AwaitHello;
  SlotClose close_;
  std::uint64_t client_id_ = 0;
  std::string name_;
  bool tcp_only_ = false;
  double connected_at_ = 0, last_heard_ = 0;

  SessionKeys keys_{};  // tx: server -> client, rx: client -> server
  bool sealed_ = false;
  FrameSealer frames_out_;
  FrameOpener frames_in_;
  ReplayWindow window_;
  std::uint64_t send_sequence_ = 0;
  std::vector<std::uint8_t> plain_;  // the opened frame or datagram the last message points into

  std::optional<Address> udp_;  // validated: a ChallengeResponse came from it
  std::optional<Address> udp_candidate_;
  std::uint64_t cookie_ = 0;
  double challenged_at_ = -1;
  double udp_credit_ = 0;        // bytes that may go out while limited
  double acked_at_ = 0;          // when the newest Ack arrived (or the address was validated)
  double limited_sent_at_ = -1;  // the last snapshot of a limited stream
  std::uint32_t newest_ack_ = 0;

  bool any_input_ = false;
  std::uint32_t input_sequence_ = 0;
  double input_flood_told_ = -1;  // when the last Error{RateLimited} for inputs went (1/s)
  RateLimiter inputs_, commands_, pings_, datagrams_, mesh_requests_;
};

}  // namespace vw::net
