#pragma once
// Connection-level arithmetic, pure: round-trip time and server clock offset from Ping/Pong, and
// token-bucket rate limits. Times are microseconds passed in by the caller.
//
//   vw::net::RttEstimator rtt;
//   // client: on Pong {client_time_us = t0 (echoed), server_time_us = ts} received at t1
//   rtt.add(t0, ts, t1);
//   auto server_now = rtt.server_time(client_now_us);   // client clock -> server clock
//   // server: one limiter per client and message kind
//   vw::net::RateLimiter inputs(vw::net::kMaxInputHz, /*burst=*/30);
//   if (!inputs.allow(now_us)) ...drop, count, and after many send Error{RateLimited}

#include <cstdint>
#include <optional>

namespace vw::net {

// One Ping/Pong exchange: the client sent at t0 (its clock), the server stamped ts (its clock),
// the client received at t1. Assuming symmetric paths: rtt = t1 - t0 and
// offset = ts - (t0 + t1) / 2, so that server_time = client_time + offset.
struct ClockSample {
  double rtt_us = 0;
  double offset_us = 0;
};
// nullopt when t1 < t0 (a reordered or forged Pong). `hold_us`: how long the Ping waited in the
// server before ts (Pong.server_hold_us), taken out of the rtt and, NTP style, out of the offset:
// the server received the Ping at ts - hold.
std::optional<ClockSample> clock_sample(std::uint64_t t0_client, std::uint64_t ts_server,
                                        std::uint64_t t1_client, std::uint64_t hold_us = 0);

// EWMA of rtt (gain 1/8) and its mean deviation (gain 1/4), as TCP does (RFC 6298); the offset is
// an EWMA (gain 1/8) too, but samples whose rtt exceeds srtt + 4 rttvar only nudge it (gain
// 1/64): a delayed Pong says little about the clock.
class RttEstimator {
 public:
  // Returns false (and ignores the sample) when t1 < t0.
  bool add(std::uint64_t t0_client, std::uint64_t ts_server, std::uint64_t t1_client,
           std::uint64_t hold_us = 0);
  bool has_sample() const { return samples_ > 0; }
  std::uint64_t samples() const { return samples_; }
  double rtt_us() const { return srtt_; }
  double rtt_deviation_us() const { return rttvar_; }
  double offset_us() const { return offset_; }
  std::uint64_t server_time(std::uint64_t client_time_us) const;
  std::uint64_t client_time(std::uint64_t server_time_us) const;

 private:
  double srtt_ = 0, rttvar_ = 0, offset_ = 0;
  std::uint64_t samples_ = 0;
};

// Token bucket: `rate_hz` tokens per second, at most `burst` saved up; allow() spends one.
class RateLimiter {
 public:
  RateLimiter(double rate_hz, double burst);
  bool allow(std::uint64_t now_us);
  std::uint64_t refused() const { return refused_; }

 private:
  double rate_hz_, burst_, tokens_;
  std::uint64_t last_us_ = 0;
  bool started_ = false;
  std::uint64_t refused_ = 0;
};

}  // namespace vw::net
