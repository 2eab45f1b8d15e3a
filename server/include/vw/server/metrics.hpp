#pragma once
// The server's figures as Prometheus text exposition (format 0.0.4), for GET /metrics. Pure: no
// sockets, no clocks; the network layer serves what render_metrics() returns. Every metric is
// listed in docs/OPERATIONS.md ("Metrics and health").

#include <array>
#include <cstddef>
#include <cstdint>
#include <string>

namespace vw::server {

struct ServerStats;

// A fixed-bucket histogram of seconds (Prometheus semantics: a value v falls in every bucket
// with v <= bound; `counts` here are per bucket, not cumulative; the last one is +Inf).
struct TickHistogram {
  // Around a 60 Hz period (16.7 ms): fine below it, coarse above.
  static constexpr std::array<double, 9> kBounds = {0.0005, 0.001, 0.002, 0.004, 0.008,
                                                    0.0167, 0.033, 0.05,  0.1};
  std::array<std::uint64_t, kBounds.size() + 1> counts{};
  std::uint64_t count = 0;
  double sum = 0;

  void observe(double seconds) {
    std::size_t i = 0;
    while (i < kBounds.size() && seconds > kBounds[i]) ++i;
    ++counts[i];
    ++count;
    sum += seconds;
  }
};

inline constexpr const char* kMetricsContentType = "text/plain; version=0.0.4; charset=utf-8";

// The exposition text: HELP and TYPE lines, then the samples, for every metric (prefix vw_).
std::string render_metrics(const ServerStats& stats);

// A label value escaped for the text format (backslash, double quote and newline).
std::string escape_label_value(const std::string& value);

}  // namespace vw::server
