// The server's per-client protocol slot (slot.hpp): the receive path shared by TCP and UDP, the
// handshake, address validation and the amplification credit, rate limits and timeouts.
#include "vw/net/slot.hpp"

#include <algorithm>
#include <cstdio>
#include <random>

namespace vw::net {

namespace {

std::uint64_t micros(double seconds) {
  return seconds > 0 ? static_cast<std::uint64_t>(seconds * 1e6) : 0;
}

std::uint64_t random_u64() {
  static thread_local std::mt19937_64 rng{std::random_device{}()};
  return rng();
}

// Seconds as printf's %g writes them ("5", "0.5"): the timeouts' reasons.
std::string seconds_text(double s) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%g", s);
  return buf;
}

// Reasons travel in Error and Bye, whose strings are capped by the protocol.
std::string clip(std::string s) {
  if (s.size() > kMaxReasonBytes) s.resize(kMaxReasonBytes);
  return s;
}

bool known_message(proto::Message t) {
  return t >= proto::Message::MIN && t <= proto::Message::MAX;
}

bool is_client_message(proto::Message t) {
  using M = proto::Message;
  switch (t) {
    case M::Hello:
    case M::MeshRequest:
    case M::Ack:
    case M::Input:
    case M::Command:
    case M::Ping:
    case M::Bye:
    case M::ChallengeResponse:
      return true;
    default:
      return false;
  }
}

// What may travel by UDP (docs/PROTOCOL.md, section 5); ChallengeResponse travels by UDP only.
bool datagram_message(proto::Message t) {
  using M = proto::Message;
  return t == M::Input || t == M::Ack || t == M::Ping || t == M::Command ||
         t == M::ChallengeResponse;
}

}  // namespace

ServerSlot::ServerSlot(const ClientBudget& budget, SlotCounters& counters, SlotSink& sink,
                       double now)
    : budget_(budget),
      counters_(counters),
      sink_(sink),
      connected_at_(now),
      last_heard_(now),
      inputs_(budget.inputs_per_second, budget.input_burst),
      commands_(budget.commands_per_second, budget.command_burst),
      pings_(budget.pings_per_second, budget.ping_burst),
      datagrams_(budget.datagrams_per_second, budget.datagram_burst),
      mesh_requests_(budget.mesh_requests_per_second, budget.mesh_request_burst) {}

// ---- In -------------------------------------------------------------------------------------

SlotMessage ServerSlot::on_frame(std::span<const std::uint8_t> frame, const SlotTime& t) {
  if (closed()) return {};
  ++counters_.frames_in;
  if (sealed_) {
    auto opened = frames_in_.open(frame);
    if (!opened) {
      ++counters_.frames_unauthentic;  // changed, injected or replayed on the way
      refuse(proto::ErrorCode::Malformed, opened.error().message);
      return {};
    }
    plain_ = std::move(*opened);
  } else {
    plain_.assign(frame.begin(), frame.end());  // the Hello: the world reads it after this call
  }
  last_heard_ = t.now;
  return message(plain_, false, nullptr, t);
}

SlotMessage ServerSlot::on_datagram(std::span<const std::uint8_t> datagram, const Address& from,
                                    const SlotTime& t) {
  // Before Accept there are no keys (all zero, known to anyone): nothing to open.
  if (closed() || !sealed_) return {};
  auto opened = open(keys_.rx, Direction::ClientToServer, datagram, &window_);
  if (!opened) {
    // Anyone can forge a header: a failed datagram says nothing about the slot.
    ++counters_.datagram_faults[std::size_t(opened.error().fault)];
    return {};
  }
  if (!datagrams_.allow(micros(t.now))) {
    refuse(
        proto::ErrorCode::RateLimited,
        "more than " + std::to_string(int(budget_.datagrams_per_second)) + " datagrams per second");
    return {};
  }
  last_heard_ = t.now;
  if (udp_ && *udp_ == from) {
    udp_credit_ = std::min(budget_.max_udp_credit,
                           udp_credit_ + budget_.amplification * double(datagram.size()));
  } else {
    // A new address (the first, or NAT rebinding, or someone spoofing this client's source):
    // it is streamed to only once it answers a Challenge, which costs less than 3x this datagram.
    challenge(from, datagram.size(), t.now);
  }
  plain_ = std::move(opened->payload);
  return message(plain_, true, &from, t);
}

// One envelope by either channel: verified, checked, on its channel, within its rate.
SlotMessage ServerSlot::message(std::span<const std::uint8_t> payload, bool udp,
                                const Address* from, const SlotTime& t) {
  using M = proto::Message;
  const std::string where = udp ? "datagram: " : "";
  auto env = open_envelope(payload, udp ? kMaxDatagramPayload : budget_.max_frame_bytes);
  if (!env) {
    refuse(proto::ErrorCode::Malformed, where + env.error().message);
    return {};
  }
  const proto::Envelope& m = **env;
  const M type = m.message_type();
  if (!known_message(type)) {
    ++counters_.unknown_messages;  // a newer client's message: receivers drop what they do not know
    return {};
  }
  if (!udp && !is_client_message(type)) {
    refuse(proto::ErrorCode::Malformed, message_name(type) + " is a server message");
    return {};
  }
  if (state_ == State::AwaitHello) {
    if (udp) return {};  // unreachable: datagrams are routed by a client id given in Accept
    if (type != M::Hello) {
      refuse(proto::ErrorCode::Malformed,
             "the first message must be Hello, not " + message_name(type));
      return {};
    }
    const proto::Hello& hello = *m.message_as_Hello();
    if (hello.protocol_version() != kProtocolVersion) {
      refuse(proto::ErrorCode::BadVersion, "protocol version " +
                                               std::to_string(hello.protocol_version()) +
                                               " is not supported; this server speaks version " +
                                               std::to_string(kProtocolVersion));
      return {};
    }
    if (auto ok = check_hello(hello); !ok) {
      refuse(proto::ErrorCode::Malformed, ok.error().message);
      return {};
    }
    return {&m, type, false, 0};
  }
  // Input poses are judged by the world's authority (a bad one is corrected, not refused).
  if (type != M::Input) {
    if (auto ok = check_envelope(m); !ok) {
      refuse(proto::ErrorCode::Malformed, where + ok.error().message);
      return {};
    }
  }
  if (!udp && type == M::Hello) {
    refuse(proto::ErrorCode::Malformed, "Hello sent twice");
    return {};
  }
  if (udp ? !datagram_message(type) : type == M::ChallengeResponse) {
    // On the wrong channel: dropped and counted, never fatal (a datagram may be replayed or
    // reflected; the TCP stream is the session).
    ++counters_.wrong_channel;
    return {};
  }
  switch (type) {
    case M::Input: {
      ++counters_.inputs;
      const proto::Input& in = *m.message_as_Input();
      if (!in.head() || !in.left_hand() || !in.right_hand()) {
        refuse(proto::ErrorCode::Malformed, "Input needs head, left_hand and right_hand");
        return {};
      }
      if (!inputs_.allow(micros(t.now))) {
        ++counters_.inputs_rate_limited;  // over the rate: the newest of the rest will do
        if (input_flood_told_ < 0 || t.now - input_flood_told_ >= 1.0) {  // one frame a second
          input_flood_told_ = t.now;
          ++counters_.input_flood_errors;
          send(build_error(
              proto::ErrorCode::RateLimited,
              "Input over " + std::to_string(int(budget_.inputs_per_second)) + " Hz: dropped",
              false));
        }
        return {};
      }
      const std::uint32_t ack = in.ack_tick() != 0 ? on_ack(in.ack_tick(), t.now) : 0;
      if (any_input_ && in.sequence() <= input_sequence_) {
        ++counters_.inputs_stale;  // reordered or duplicated: a newer one is in force
        return {nullptr, type, udp, ack};
      }
      any_input_ = true;
      input_sequence_ = in.sequence();
      return {&m, type, udp, ack};
    }
    case M::Ack:
      return {nullptr, type, udp, on_ack(m.message_as_Ack()->tick(), t.now)};
    case M::Ping:
      answer_ping(*m.message_as_Ping(), udp, t);
      return {};
    case M::Command:
      ++counters_.commands;
      if (!commands_.allow(micros(t.now))) {
        refuse(proto::ErrorCode::RateLimited, "more than " +
                                                  std::to_string(int(budget_.commands_per_second)) +
                                                  " commands per second");
        return {};
      }
      return {&m, type, udp, 0};
    case M::MeshRequest: {
      if (!mesh_requests_.allow(micros(t.now))) {
        refuse(proto::ErrorCode::RateLimited, "too many MeshRequests");
        return {};
      }
      const auto n = m.message_as_MeshRequest()->hashes()->size();
      if (n > budget_.max_mesh_hashes) {
        refuse(proto::ErrorCode::TooLarge,
               "MeshRequest asks for " + std::to_string(n) + " meshes; at most " +
                   std::to_string(budget_.max_mesh_hashes) + " at once");
        return {};
      }
      return {&m, type, udp, 0};
    }
    case M::Bye: {
      const auto* reason = m.message_as_Bye()->reason();
      finish({proto::ErrorCode::None, reason ? "Bye: " + reason->str() : "Bye", true});
      return {};
    }
    case M::ChallengeResponse:
      on_challenge_response(*m.message_as_ChallengeResponse(), *from, t.now);
      return {};
    default:
      return {};
  }
}

void ServerSlot::answer_ping(const proto::Ping& m, bool udp, const SlotTime& t) {
  if (!pings_.allow(micros(t.now))) return;  // over the Ping rate: not answered
  PongInfo p;
  p.client_time_us = m.client_time_us();
  p.server_time_us = micros(t.now);
  p.server_tick = t.tick;
  // The Ping waited in the inbox for this pump: say how long, so that the client can take it
  // out of its round trip and clock offset (docs/PROTOCOL.md, "Clock and RTT").
  const double received = t.received_at >= 0 ? std::min(t.received_at, t.now) : t.now;
  p.server_hold_us = static_cast<std::uint32_t>(std::clamp((t.now - received) * 1e6, 0.0, 1e6));
  auto pong = build_pong(p);
  if (udp) {
    send_datagram(pong, t.now);
  } else {
    send(pong);
  }
}

std::uint32_t ServerSlot::on_ack(std::uint32_t tick, double now) {
  if (tick > newest_ack_) {
    newest_ack_ = tick;
    acked_at_ = now;
  }
  return tick;
}

void ServerSlot::challenge(const Address& from, std::size_t bytes_in, double now) {
  if (udp_candidate_ != from) {
    udp_candidate_ = from;
    cookie_ = random_u64() | 1u;
    challenged_at_ = -1;
  }
  if (challenged_at_ >= 0 && now - challenged_at_ < budget_.challenge_interval) return;
  auto sealed = seal(keys_.tx, Direction::ServerToClient, client_id_, send_sequence_++,
                     build_challenge(cookie_));
  // One Challenge per datagram received at most, and never more bytes than 3x that datagram.
  if (!sealed || double(sealed->size()) > budget_.amplification * double(bytes_in)) return;
  challenged_at_ = now;
  ++counters_.challenges_sent;
  sink_.send_datagram(from, std::move(*sealed));
}

bool ServerSlot::on_challenge_response(const proto::ChallengeResponse& m, const Address& from,
                                       double now) {
  if (!udp_candidate_ || *udp_candidate_ != from || m.cookie() != cookie_) {
    ++counters_.challenges_failed;
    return false;
  }
  udp_ = from;
  udp_candidate_.reset();
  acked_at_ = now;  // the stream starts: the client has ack_grace to ack it
  udp_credit_ = budget_.amplification * double(kMaxDatagramBytes);
  ++counters_.addresses_validated;
  return true;
}

bool ServerSlot::accept(const proto::Hello& m, const SlotHandshake& h) {
  if (state_ != State::AwaitHello) return false;
  name_ = m.client_name() && m.client_name()->size() > 0 ? m.client_name()->str() : "client";
  if (h.auth_key) {
    // A closed server: the connect token says who this is and holds the slot's keys.
    const std::string_view token =
        m.auth_token() ? m.auth_token()->string_view() : std::string_view{};
    auto claims = open_token(*h.auth_key, token, h.wall_unix, h.server_names);
    if (!claims) {
      ++counters_.tokens_refused[std::size_t(claims.error().fault)];
      refuse(proto::ErrorCode::Unauthorised, claims.error().message);
      return false;
    }
    const std::string id(claims->token_id.begin(), claims->token_id.end());
    if (h.used_tokens && h.used_tokens->contains(id)) {
      ++counters_.tokens_refused[std::size_t(TokenFault::Replayed)];
      refuse(proto::ErrorCode::Unauthorised,
             "the connect token was already used; ask the backend for a new one");
      return false;
    }
    if (h.id_taken && h.id_taken(claims->client_id)) {
      ++counters_.tokens_refused[std::size_t(TokenFault::Replayed)];
      refuse(proto::ErrorCode::Unauthorised, "this client id is already connected");
      return false;
    }
    if (h.used_tokens) h.used_tokens->emplace(id, claims->expires_unix);
    client_id_ = claims->client_id;
    name_ = claims->user;
    keys_ = {claims->server_to_client, claims->client_to_server};
    send(build_accept({}));
  } else {
    // An open server: anyone may join, but the keys come from an X25519 agreement, never the wire.
    if (!m.key_exchange()) {
      refuse(proto::ErrorCode::Unauthorised,
             "this server is open: Hello.key_exchange (a 32-byte X25519 public key) is "
             "required; it admits no connect tokens");
      return false;
    }
    const auto kx = KeyExchange::generate();
    auto keys = kx.server_keys({m.key_exchange()->data(), m.key_exchange()->size()});
    if (!keys) {
      refuse(proto::ErrorCode::Malformed, keys.error().message);
      return false;
    }
    do {
      client_id_ = random_u64();
    } while (client_id_ == 0 || (h.id_taken && h.id_taken(client_id_)));
    keys_ = *keys;
    send(build_accept(kx.public_key()));
  }
  frames_out_ = FrameSealer(keys_.tx, Direction::ServerToClient);
  frames_in_ = FrameOpener(keys_.rx, Direction::ClientToServer);
  sealed_ = true;
  tcp_only_ = !h.udp || m.tcp_only();
  return true;
}

void ServerSlot::activate() {
  if (state_ == State::AwaitHello && sealed_) state_ = State::Active;
}

void ServerSlot::advance(double now) {
  if (state_ == State::AwaitHello && now - connected_at_ > budget_.hello_timeout) {
    refuse(proto::ErrorCode::Timeout,
           "no Hello within " + seconds_text(budget_.hello_timeout) + " s");
  } else if (state_ == State::Active && now - last_heard_ > budget_.timeout) {
    refuse(proto::ErrorCode::Timeout,
           "nothing received for " + seconds_text(budget_.timeout) + " s");
  } else if (state_ == State::Active && udp_ && !tcp_only_ && now - acked_at_ > budget_.timeout) {
    refuse(proto::ErrorCode::Timeout,
           "no snapshot acknowledged for " + seconds_text(budget_.timeout) + " s");
  }
}

// ---- Out ------------------------------------------------------------------------------------

Result<std::vector<std::uint8_t>> ServerSlot::frame(std::span<const std::uint8_t> envelope,
                                                    std::size_t max_frame_bytes) {
  return sealed_ ? frames_out_.seal(envelope, max_frame_bytes)
                 : net::frame(envelope, max_frame_bytes);
}

Result<void> ServerSlot::send(std::span<const std::uint8_t> envelope, std::size_t max_frame_bytes) {
  if (closed()) return {};
  auto f = frame(envelope, max_frame_bytes);
  if (!f) return std::unexpected(f.error());
  sink_.send_frame(std::move(*f));
  return {};
}

bool ServerSlot::acking(double now) const {
  return now - acked_at_ <= budget_.ack_grace;
}

bool ServerSlot::stream_open(double now) {
  if (closed()) return false;
  if (tcp_only_) return true;
  if (!udp_) return false;
  if (acking(now)) return true;
  if (limited_sent_at_ >= 0 && now - limited_sent_at_ < budget_.unacked_snapshot_interval) {
    return false;
  }
  limited_sent_at_ = now;
  return true;
}

Result<bool> ServerSlot::send_datagram(std::span<const std::uint8_t> envelope, double now) {
  if (!udp_ || closed()) return false;
  const bool limited = !acking(now);
  const double size = double(envelope.size() + kDatagramHeaderBytes + kDatagramTagBytes);
  if (limited && udp_credit_ < size) {
    ++counters_.amplification_limited;  // not acking: at most 3x what it sends us
    return false;
  }
  if (limited) udp_credit_ -= size;
  auto sealed = seal(keys_.tx, Direction::ServerToClient, client_id_, send_sequence_++, envelope);
  if (!sealed) return std::unexpected(sealed.error());
  sink_.send_datagram(*udp_, std::move(*sealed));
  return true;
}

void ServerSlot::refuse(proto::ErrorCode code, std::string reason) {
  if (closed()) return;
  (void)send(build_error(code, clip(reason), true));
  ++counters_.dropped;
  if (static_cast<std::size_t>(code) < counters_.dropped_by_code.size()) {
    ++counters_.dropped_by_code[static_cast<std::size_t>(code)];
  }
  finish({code, std::move(reason), false});
}

void ServerSlot::bye(std::string_view reason) {
  if (closed()) return;
  (void)send(build_bye(clip(std::string(reason))));
  finish({proto::ErrorCode::None, std::string(reason), false});
}

void ServerSlot::closed_by_peer(std::string reason) {
  finish({proto::ErrorCode::None, std::move(reason), true});
}

void ServerSlot::finish(SlotClose why) {
  if (closed()) return;
  close_ = std::move(why);
  close_.was_active = state_ == State::Active;
  state_ = State::Closed;
  sink_.close();
}

}  // namespace vw::net
