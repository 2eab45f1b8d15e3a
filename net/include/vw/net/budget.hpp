#pragma once
// Per-client budgets (yojimbo's model: every slot has bounded rates and queues; running out is a
// disconnect reason, never a crash), in one struct read by the network layer (TCP bytes and
// frames, the send queue) and by the ServerSlot (everything else). Pure: the caller passes time.

#include <algorithm>
#include <cstddef>
#include <cstdint>

#include "vw/net/frames.hpp"

namespace vw::net {

// A token bucket: `rate` tokens per second, at most `burst` saved up.
class TokenBucket {
 public:
  TokenBucket() = default;
  TokenBucket(double rate, double burst) : rate_(rate), burst_(burst), tokens_(burst) {}
  // Takes n tokens at time `now` (seconds, monotonic); false when there are not enough.
  bool take(double now, double n = 1.0) {
    if (last_ >= 0 && now > last_) tokens_ = std::min(burst_, tokens_ + (now - last_) * rate_);
    last_ = std::max(last_, now);
    if (tokens_ < n) return false;
    tokens_ -= n;
    return true;
  }

 private:
  double rate_ = 0, burst_ = 0, tokens_ = 0, last_ = -1;
};

struct ClientBudget {
  // The network layer: TCP in, and the reliable queue out.
  double frames_per_second = 240, frame_burst = 480;           // TCP frames in
  double bytes_per_second = 256 * 1024, byte_burst = 1 << 20;  // TCP bytes in
  std::size_t max_frame_bytes = kMaxClientFrameBytes;          // one TCP frame in
  std::size_t max_reliable_queue = 64u << 20;                  // bytes queued for a slow TCP reader
  // The slot: messages in. Over a message's rate the client is dropped with RateLimited, except
  // Input (the newest of the rest will do; one Error{RateLimited} a second) and Ping (unanswered).
  double datagrams_per_second = 480, datagram_burst = 960;  // UDP datagrams in (sealed ok)
  double inputs_per_second = kMaxInputHz, input_burst = kMaxInputHz / 4.0;
  double commands_per_second = kMaxCommandHz, command_burst = kMaxCommandHz;
  double pings_per_second = kMaxPingHz, ping_burst = kMaxPingHz;
  double mesh_requests_per_second = 4, mesh_request_burst = 16;
  std::size_t max_mesh_hashes = 4096;  // per MeshRequest
  // The slot: the UDP stream (docs/PROTOCOL.md, section 5).
  double amplification = 3.0;            // bytes out per byte in, unvalidated or unacked
  double max_udp_credit = 3.0 * 65536;   // credit saved up at most
  double challenge_interval = 0.1;       // s between Challenges to one slot
  double ack_grace = 1.0;                // s without an Ack before the stream is limited
  double unacked_snapshot_interval = 1;  // s: the floor rate of a limited stream
  // The slot: timeouts (ServerConfig's --hello-timeout and --timeout).
  double hello_timeout = 5.0;  // s from connecting to Hello
  double timeout = 10.0;       // s with nothing received, or (UDP) no snapshot acknowledged
};

}  // namespace vw::net
