#pragma once
// The server-slot fuzz target's driver (net/slot.hpp), also replayed by
// tests/test_fuzz_regressions.cpp. Input: one mode byte (bit 0: a closed server, connect tokens
// with a fixed AuthKey; else an open server, X25519; bit 1: the server streams TCP only), then
// records (fuzz_input.hpp). A record's tag: bits 0-2 the kind, bits 3-4 the source address (one
// of four), bits 5-7 the time it advances the clock (4 ms each).
//   0 raw TCP frame payload          4 the clock jumps (bytes[0] x 50 ms), then advance()
//   1 envelope framed as the client  5 the server sends the bytes: a frame, and a datagram
//     would (sealed after Accept)      (send_datagram, when stream_open)
//   2 raw datagram                   6 a ChallengeResponse to the newest Challenge, sealed
//   3 envelope sealed as a datagram  7 the client's real Hello (token or key exchange); the
//     with the client's keys and id    world accepts it and activates the slot
// Everything the slot sends is opened as the client would: every frame after Accept must open
// in order. Invariants (trap on failure): nothing is sent after close; a refusal closes with
// one Error counted by its code; no address but the validated one gets a datagram beyond 3x what
// it sent, and the validated one only its credit while it does not ack; counters add up.
#include <array>
#include <cstdint>
#include <optional>
#include <span>
#include <string>
#include <unordered_map>
#include <vector>

#include "fuzz_input.hpp"
#include "vw/net/channel.hpp"
#include "vw/net/datagram.hpp"
#include "vw/net/frames.hpp"
#include "vw/net/slot.hpp"
#include "vw/net/token.hpp"

namespace vwfuzz {

inline void check(bool ok) {
  if (!ok) __builtin_trap();
}

struct SlotRun {
  bool accepted = false, active = false, validated = false, closed = false;
  vw::proto::ErrorCode close_code = vw::proto::ErrorCode::None;
};

inline constexpr const char* kSlotServerName = "127.0.0.1:28777";
inline constexpr std::uint64_t kSlotWallUnix = 1'000'000;

// The closed server's key, fixed so that runs repeat (mint_token's nonce and ids do not matter).
inline vw::net::AuthKey slot_auth_key() {
  vw::net::AuthKey k;
  k.bytes = fuzz_key();
  return k;
}

inline vw::net::Address slot_address(unsigned i) {
  vw::net::Address a;
  a.address = {0, 0, 0,    0,    0,   0, 0, 0,
               0, 0, 0xff, 0xff, 127, 0, 0, static_cast<std::uint8_t>(1 + i)};
  a.port = static_cast<std::uint16_t>(40000 + i);
  return a;
}

class SlotScript final : public vw::net::SlotSink {
 public:
  explicit SlotScript(std::uint8_t mode)
      : closed_server_((mode & 1) != 0),
        udp_server_((mode & 2) == 0),
        slot_(budget_, counters_, *this, now_) {}

  SlotRun run(Records& records) {
    while (auto rec = records.next()) {
      now_ += 0.004 * double(rec->tag >> 5);
      const unsigned from = (rec->tag >> 3) & 3;
      const std::size_t dropped = counters_.dropped;
      const bool was_closed = slot_.closed();
      step(rec->tag & 7, from, rec->bytes);
      check(counters_.dropped <= dropped + 1);  // one Error per refusal, and it closes
      if (counters_.dropped > dropped) check(slot_.closed() && !was_closed);
      if (was_closed) check(counters_.dropped == dropped);
      check_counters();
    }
    SlotRun r;
    r.accepted = slot_.sealed();
    r.active = active_seen_;
    r.validated = validated_seen_;
    r.closed = slot_.closed();
    r.close_code = slot_.close_reason().code;
    return r;
  }

  // ---- SlotSink: what the client (and the invariants) see ----
  void send_frame(std::vector<std::uint8_t> frame) override {
    check(!sink_closed_);
    check(frame.size() >= vw::net::kFrameHeaderBytes);
    const std::span<const std::uint8_t> payload =
        std::span(frame).subspan(vw::net::kFrameHeaderBytes);
    if (client_sealed_) {
      auto plain = client_in_.open(payload);
      check(plain.has_value());  // the slot's frames open, in order, with the client's keys
      check(vw::net::open_message(*plain).has_value());
      return;
    }
    auto env = vw::net::open_message(payload);
    check(env.has_value());
    if ((*env)->message_type() == vw::proto::Message::Accept) on_accept(**env);
  }

  void send_datagram(const vw::net::Address& to, std::vector<std::uint8_t> datagram) override {
    check(!sink_closed_);
    check(datagram.size() <= vw::net::kMaxDatagramBytes);
    const auto& validated = slot_.udp_address();
    Traffic& tr = traffic_[key(to)];
    if (validated && *validated == to) {
      if (!slot_.acking(now_)) tr.limited_out += double(datagram.size());
      check(tr.limited_out <= budget_.amplification * double(tr.in) + tr.credit_granted);
    } else {
      tr.unvalidated_out += double(datagram.size());
      check(tr.unvalidated_out <= budget_.amplification * double(tr.in));
    }
    auto opened = vw::net::open(client_keys_.rx, vw::net::Direction::ServerToClient, datagram,
                                &client_window_);
    check(opened.has_value());  // sealed with the slot's keys, a fresh sequence
    auto env = vw::net::open_message(opened->payload);
    check(env.has_value());
    if ((*env)->message_type() == vw::proto::Message::Challenge) {
      ++challenges_seen_;
      challenge_ = {to, (*env)->message_as_Challenge()->cookie()};
    }
  }

  void close() override {
    check(!sink_closed_);
    sink_closed_ = true;
  }

 private:
  struct Traffic {
    std::uint64_t in = 0;  // datagram bytes from this address
    double unvalidated_out = 0, limited_out = 0, credit_granted = 0;
  };
  static std::string key(const vw::net::Address& a) {
    return std::string(a.address.begin(), a.address.end()) + std::to_string(a.port);
  }

  void step(unsigned kind, unsigned from, std::span<const std::uint8_t> bytes) {
    const vw::net::SlotTime t{now_, now_ - 0.001, tick_++};
    switch (kind) {
      case 0:
        frame_in(bytes, t);
        break;
      case 1:
        if (client_sealed_) {
          if (auto f = client_out_.seal(bytes, vw::net::kMaxMeshesFrameBytes)) {
            frame_in(std::span(*f).subspan(vw::net::kFrameHeaderBytes), t);
          }
        } else {
          frame_in(bytes, t);
        }
        break;
      case 2:
        datagram_in(bytes, from, t);
        break;
      case 3:
        if (auto d = vw::net::seal(client_keys_.tx, vw::net::Direction::ClientToServer,
                                   slot_.client_id(), client_sequence_++, bytes)) {
          datagram_in(*d, from, t);
        }
        break;
      case 4:
        now_ += 0.05 * double(bytes.empty() ? 1 : bytes[0]);
        slot_.advance(now_);
        break;
      case 5: {
        // The world sends only what it built: a message that opens (the slot does not check),
        // and never a Challenge (address validation is the slot's own, counted by it).
        const std::vector<std::uint8_t> envelope(bytes.begin(), bytes.end());
        auto opened = vw::net::open_message(envelope);
        if (!opened || (*opened)->message_type() == vw::proto::Message::Challenge) break;
        (void)slot_.send(envelope, vw::net::kMaxMeshesFrameBytes);
        if (slot_.active() && slot_.stream_open(now_)) (void)slot_.send_datagram(envelope, now_);
        break;
      }
      case 6:
        if (challenge_) {
          const auto reply = vw::net::build_challenge_response(challenge_->second);
          if (auto d = vw::net::seal(client_keys_.tx, vw::net::Direction::ClientToServer,
                                     slot_.client_id(), client_sequence_++, reply)) {
            const auto at = challenge_->first;
            for (unsigned i = 0; i < 4; ++i) {
              if (slot_address(i) == at) datagram_in(*d, i, t);
            }
          }
        }
        break;
      default:
        frame_in(client_hello(bytes), t);
        break;
    }
    slot_.advance(now_);
    validated_seen_ = validated_seen_ || slot_.udp_address().has_value();
  }

  std::vector<std::uint8_t> client_hello(std::span<const std::uint8_t> name) {
    vw::net::HelloInfo h;
    h.client_name.assign(name.begin(), name.begin() + std::min<std::size_t>(name.size(), 32));
    for (char& c : h.client_name) c = static_cast<char>('a' + (std::uint8_t(c) % 26));
    h.tcp_only = !name.empty() && (name[0] & 0x80) != 0;
    if (closed_server_) {
      auto token = vw::net::mint_token(slot_auth_key(), "fuzz", kSlotServerName, kSlotWallUnix, 60);
      check(token.has_value());
      token_keys_ = token->client_keys();
      h.auth_token = vw::net::private_text(*token);
    } else {
      h.key_exchange.assign(kx_.public_key().begin(), kx_.public_key().end());
    }
    return vw::net::build_hello(h);
  }

  void on_accept(const vw::proto::Envelope& env) {
    if (token_keys_) {
      client_keys_ = *token_keys_;
    } else {
      const auto* kx = env.message_as_Accept()->key_exchange();
      check(kx != nullptr);
      auto keys = kx_.client_keys({kx->data(), kx->size()});
      if (!keys) return;  // the Hello's key was not ours (a fuzzed Hello): the client cannot go on
      client_keys_ = *keys;
    }
    client_out_ = vw::net::FrameSealer(client_keys_.tx, vw::net::Direction::ClientToServer);
    client_in_ = vw::net::FrameOpener(client_keys_.rx, vw::net::Direction::ServerToClient);
    client_sealed_ = true;
  }

  void frame_in(std::span<const std::uint8_t> payload, const vw::net::SlotTime& t) {
    const bool was_closed = slot_.closed();
    const auto frames = counters_.frames_in;
    auto m = slot_.on_frame(payload, t);
    check(counters_.frames_in == frames + (was_closed ? 0 : 1));
    if (was_closed) check(!m && m.ack == 0);
    world(m);
  }

  void datagram_in(std::span<const std::uint8_t> datagram, unsigned from,
                   const vw::net::SlotTime& t) {
    const auto at = slot_address(from);
    traffic_[key(at)].in += datagram.size();
    const auto validated = slot_.udp_address();
    const bool was_closed = slot_.closed();
    auto m = slot_.on_datagram(datagram, at, t);
    if (was_closed) check(!m && m.ack == 0);
    if (m) check(m.udp);
    if (slot_.udp_address() && slot_.udp_address() != validated) {
      // Validated now: the stream's first credit (slot.cpp: amplification x one full datagram).
      traffic_[key(*slot_.udp_address())].credit_granted +=
          budget_.amplification * double(vw::net::kMaxDatagramBytes);
    }
    world(m);
  }

  // The little world logic a slot needs: Hello -> accept + Welcome (here: activate).
  void world(const vw::net::SlotMessage& m) {
    if (!m) return;
    check(!slot_.closed());
    if (m.type == vw::proto::Message::Hello) {
      check(!m.udp && !slot_.sealed());
      vw::net::SlotHandshake h;
      const auto auth = slot_auth_key();
      const std::array<std::string, 1> names{kSlotServerName};
      if (closed_server_) {
        h.auth_key = &auth;
        h.server_names = names;
      }
      h.wall_unix = kSlotWallUnix;
      h.used_tokens = &used_tokens_;
      h.udp = udp_server_;
      if (slot_.accept(*m.envelope->message_as_Hello(), h)) {
        check(slot_.sealed() && slot_.client_id() != 0);
        slot_.activate();
        check(slot_.active());
        active_seen_ = true;
      } else {
        check(slot_.closed());
      }
    }
  }

  void check_counters() {
    std::uint64_t by_code = 0;
    for (auto n : counters_.dropped_by_code) by_code += n;
    check(by_code == counters_.dropped);
    check(counters_.dropped <= 1);  // one slot: one refusal at most
    check(counters_.challenges_sent == challenges_seen_);
    check(counters_.addresses_validated <= counters_.challenges_sent);
    check(counters_.input_flood_errors <= counters_.inputs_rate_limited);
    check(counters_.inputs_rate_limited + counters_.inputs_stale <= counters_.inputs);
    check(slot_.closed() == sink_closed_);
    if (slot_.closed() && slot_.close_reason().code != vw::proto::ErrorCode::None) {
      check(counters_.dropped == 1 && !slot_.close_reason().by_peer);
    }
    if (!slot_.sealed()) check(!slot_.udp_address().has_value() && counters_.challenges_sent == 0);
  }

  bool closed_server_, udp_server_;
  double now_ = 100.0;
  std::uint32_t tick_ = 1;
  vw::net::ClientBudget budget_{};
  vw::net::SlotCounters counters_{};
  bool sink_closed_ = false;
  vw::net::ServerSlot slot_;
  std::unordered_map<std::string, std::uint64_t> used_tokens_;

  // The client's half.
  vw::net::KeyExchange kx_ = vw::net::KeyExchange::generate();
  std::optional<vw::net::SessionKeys> token_keys_;
  vw::net::SessionKeys client_keys_{};
  bool client_sealed_ = false;
  vw::net::FrameSealer client_out_;
  vw::net::FrameOpener client_in_;
  std::uint64_t client_sequence_ = 0;
  vw::net::ReplayWindow client_window_;
  std::optional<std::pair<vw::net::Address, std::uint64_t>> challenge_;

  std::unordered_map<std::string, Traffic> traffic_;
  std::uint64_t challenges_seen_ = 0;
  bool active_seen_ = false, validated_seen_ = false;
};

inline SlotRun run_slot_script(std::span<const std::uint8_t> input) {
  if (input.empty()) return {};
  SlotScript script(input[0]);
  Records records(input.subspan(1));
  return script.run(records);
}

}  // namespace vwfuzz
