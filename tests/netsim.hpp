#pragma once
// An in-process network simulator for one direction of a link (yojimbo's network simulator):
// latency, jitter, loss, duplication and reordering from a seeded RNG, so every run is the same.
//
//   vwtest::NetSim link({.latency_us = 50'000, .jitter_us = 20'000, .loss = 0.2, .seed = 7});
//   link.send(bytes, now_us);
//   for (auto& packet : link.receive(now_us)) ...;   // everything due by now, in arrival order

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <vector>

namespace vwtest {

struct NetSimConfig {
  std::uint64_t latency_us = 0;
  std::uint64_t jitter_us = 0;  // uniform extra delay in [0, jitter_us]
  double loss = 0;              // probability a packet is dropped
  double duplicate = 0;         // probability a delivered packet arrives twice
  double reorder = 0;           // probability a packet is held back by reorder_delay_us
  std::uint64_t reorder_delay_us = 0;
  std::uint64_t seed = 1;
  std::size_t max_in_flight = 1 << 16;  // beyond this, packets are dropped (a full queue)
};

struct NetSimStats {
  std::uint64_t sent = 0, lost = 0, duplicated = 0, delivered = 0, overflowed = 0;
};

class NetSim {
 public:
  explicit NetSim(NetSimConfig cfg = {}) : cfg_(cfg), state_(cfg.seed ? cfg.seed : 1) {}

  void send(std::vector<std::uint8_t> bytes, std::uint64_t now_us) {
    ++stats_.sent;
    if (chance(cfg_.loss)) {
      ++stats_.lost;
      return;
    }
    const int copies = chance(cfg_.duplicate) ? 2 : 1;
    if (copies == 2) ++stats_.duplicated;
    for (int c = 0; c < copies; ++c) {
      if (in_flight_.size() >= cfg_.max_in_flight) {
        ++stats_.overflowed;
        return;
      }
      std::uint64_t at = now_us + cfg_.latency_us;
      if (cfg_.jitter_us > 0) at += next() % (cfg_.jitter_us + 1);
      if (chance(cfg_.reorder)) at += cfg_.reorder_delay_us;
      in_flight_.push_back({at, order_++, c == 0 ? bytes : std::vector<std::uint8_t>(bytes)});
    }
  }

  // Every packet due at or before now, by arrival time (ties: in the order sent).
  std::vector<std::vector<std::uint8_t>> receive(std::uint64_t now_us) {
    std::vector<Packet> due;
    std::vector<Packet> keep;
    for (auto& p : in_flight_) (p.at <= now_us ? due : keep).push_back(std::move(p));
    in_flight_ = std::move(keep);
    std::sort(due.begin(), due.end(), [](const Packet& a, const Packet& b) {
      return a.at != b.at ? a.at < b.at : a.order < b.order;
    });
    std::vector<std::vector<std::uint8_t>> out;
    out.reserve(due.size());
    for (auto& p : due) out.push_back(std::move(p.bytes));
    stats_.delivered += out.size();
    return out;
  }

  std::size_t in_flight() const { return in_flight_.size(); }
  const NetSimStats& stats() const { return stats_; }

 private:
  struct Packet {
    std::uint64_t at;
    std::uint64_t order;
    std::vector<std::uint8_t> bytes;
  };
  // splitmix64: tiny, seedable, the same on every platform (std distributions are not).
  std::uint64_t next() {
    std::uint64_t z = (state_ += 0x9e3779b97f4a7c15ull);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
    return z ^ (z >> 31);
  }
  bool chance(double p) {
    if (p <= 0) return false;
    return static_cast<double>(next() >> 11) * 0x1.0p-53 < p;
  }

  NetSimConfig cfg_;
  std::uint64_t state_;
  std::uint64_t order_ = 0;
  std::vector<Packet> in_flight_;
  NetSimStats stats_;
};

}  // namespace vwtest
