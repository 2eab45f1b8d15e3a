#pragma once
// Per-client budgets (yojimbo's model: every slot has bounded rates and queues; running out is a
// disconnect reason, never a crash). Pure: the caller passes the time.

#include <algorithm>
#include <cstdint>

namespace vw::server {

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
  double frames_per_second = 240, frame_burst = 480;           // TCP frames in
  double bytes_per_second = 256 * 1024, byte_burst = 1 << 20;  // TCP bytes in
  double datagrams_per_second = 480, datagram_burst = 960;     // UDP datagrams in (sealed ok)
  double commands_per_second = 30, command_burst = 60;         // Command messages
  double mesh_requests_per_second = 4, mesh_request_burst = 16;
  std::size_t max_frame_bytes = 64 * 1024;      // one TCP frame in (clients send small ones)
  std::size_t max_reliable_queue = 64u << 20;   // bytes queued for a slow TCP reader
  std::size_t max_mesh_reply_bytes = 1u << 20;  // per Meshes frame; larger replies are split
  std::size_t max_mesh_hashes = 4096;           // per MeshRequest
  std::size_t max_name_length = 64;
};

}  // namespace vw::server
