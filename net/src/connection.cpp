// Round-trip time, clock offset and rate limits: arithmetic on times the caller passes in.
#include "vw/net/connection.hpp"

#include <algorithm>
#include <cmath>

namespace vw::net {

std::optional<ClockSample> clock_sample(std::uint64_t t0, std::uint64_t ts, std::uint64_t t1,
                                        std::uint64_t hold) {
  if (t1 < t0) return std::nullopt;
  const double total = double(t1 - t0);
  const double h = std::min(double(hold), total);  // a hold longer than the round trip: a lie
  // NTP: offset = ((T2 - T1) + (T3 - T4)) / 2 with T2 = ts - h, T3 = ts; i.e. ts - h/2 - mid,
  // mid = (t0 + t1) / 2 computed without overflowing (t0 + t1).
  const double mid = double(t0) + 0.5 * total;
  return ClockSample{total - h, double(ts) - 0.5 * h - mid};
}

bool RttEstimator::add(std::uint64_t t0, std::uint64_t ts, std::uint64_t t1, std::uint64_t hold) {
  const auto s = clock_sample(t0, ts, t1, hold);
  if (!s) return false;
  if (samples_ == 0) {
    srtt_ = s->rtt_us;
    rttvar_ = s->rtt_us / 2;
    offset_ = s->offset_us;
  } else {
    const bool delayed = s->rtt_us > srtt_ + 4 * rttvar_;
    rttvar_ += 0.25 * (std::abs(srtt_ - s->rtt_us) - rttvar_);
    srtt_ += 0.125 * (s->rtt_us - srtt_);
    offset_ += (delayed ? 1.0 / 64 : 0.125) * (s->offset_us - offset_);
  }
  ++samples_;
  return true;
}

std::uint64_t RttEstimator::server_time(std::uint64_t client_time_us) const {
  const double t = double(client_time_us) + offset_;
  return t <= 0 ? 0 : static_cast<std::uint64_t>(std::llround(t));
}

std::uint64_t RttEstimator::client_time(std::uint64_t server_time_us) const {
  const double t = double(server_time_us) - offset_;
  return t <= 0 ? 0 : static_cast<std::uint64_t>(std::llround(t));
}

RateLimiter::RateLimiter(double rate_hz, double burst)
    : rate_hz_(rate_hz), burst_(std::max(1.0, burst)), tokens_(std::max(1.0, burst)) {}

bool RateLimiter::allow(std::uint64_t now_us) {
  if (started_ && now_us > last_us_) {
    tokens_ = std::min(burst_, tokens_ + double(now_us - last_us_) * 1e-6 * rate_hz_);
  }
  if (!started_ || now_us > last_us_) last_us_ = now_us;
  started_ = true;
  if (tokens_ >= 1.0) {
    tokens_ -= 1.0;
    return true;
  }
  ++refused_;
  return false;
}

}  // namespace vw::net
