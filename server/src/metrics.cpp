// ServerStats as Prometheus text exposition (version 0.0.4). Pure: no Asio, no clocks.
#include "vw/server/metrics.hpp"

#include <charconv>
#include <cmath>
#include <string_view>

#include "vw/net/datagram.hpp"
#include "vw/server/server.hpp"

namespace vw::server {
namespace {

std::string number(double v) {
  if (std::isnan(v)) return "NaN";
  if (std::isinf(v)) return v > 0 ? "+Inf" : "-Inf";
  char buf[64];
  const auto r = std::to_chars(buf, buf + sizeof buf, v);
  return std::string(buf, r.ptr);
}

// A bucket bound, in fixed notation ("0.0005", not "5e-04").
std::string bound(double v) {
  char buf[64];
  const auto r = std::to_chars(buf, buf + sizeof buf, v, std::chars_format::fixed);
  return std::string(buf, r.ptr);
}

std::string number(std::uint64_t v) {
  return std::to_string(v);
}

// "too short" -> "too_short": label values stay identifiers.
std::string snake(std::string_view s) {
  std::string out(s);
  for (char& c : out) {
    if (c == ' ' || c == '-') c = '_';
  }
  return out;
}

class Writer {
 public:
  // A family: HELP and TYPE, once.
  Writer& family(std::string_view name, std::string_view type, std::string_view help) {
    out_ += "# HELP ";
    out_ += name;
    out_ += ' ';
    for (char c : help) {  // HELP text escapes backslash and newline
      if (c == '\\') {
        out_ += "\\\\";
      } else if (c == '\n') {
        out_ += "\\n";
      } else {
        out_ += c;
      }
    }
    out_ += "\n# TYPE ";
    out_ += name;
    out_ += ' ';
    out_ += type;
    out_ += '\n';
    return *this;
  }
  template <class V>
  Writer& sample(std::string_view name, V value, std::string_view label = {},
                 std::string_view label_value = {}) {
    out_ += name;
    if (!label.empty()) {
      out_ += '{';
      out_ += label;
      out_ += "=\"";
      out_ += escape_label_value(std::string(label_value));
      out_ += "\"}";
    }
    out_ += ' ';
    out_ += number(value);
    out_ += '\n';
    return *this;
  }
  template <class V>
  void gauge(std::string_view name, std::string_view help, V value) {
    family(name, "gauge", help).sample(name, value);
  }
  void counter(std::string_view name, std::string_view help, std::uint64_t value) {
    family(name, "counter", help).sample(name, value);
  }
  void histogram(std::string_view name, std::string_view help, const TickHistogram& h) {
    family(name, "histogram", help);
    const std::string bucket = std::string(name) + "_bucket";
    std::uint64_t cumulative = 0;
    for (std::size_t i = 0; i < TickHistogram::kBounds.size(); ++i) {
      cumulative += h.counts[i];
      sample(bucket, cumulative, "le", bound(TickHistogram::kBounds[i]));
    }
    cumulative += h.counts.back();
    sample(bucket, cumulative, "le", "+Inf");
    sample(std::string(name) + "_sum", h.sum);
    sample(std::string(name) + "_count", cumulative);
  }
  std::string take() { return std::move(out_); }

 private:
  std::string out_;
};

}  // namespace

std::string escape_label_value(const std::string& value) {
  std::string out;
  out.reserve(value.size());
  for (char c : value) {
    if (c == '\\') {
      out += "\\\\";
    } else if (c == '"') {
      out += "\\\"";
    } else if (c == '\n') {
      out += "\\n";
    } else {
      out += c;
    }
  }
  return out;
}

std::string render_metrics(const ServerStats& s) {
  const CoreCounters& c = s.core;
  Writer w;
  w.gauge("vw_clients", "Welcomed client sessions", s.clients);
  w.gauge("vw_connections", "Open TCP connections (including those before Hello)", s.connections);
  w.gauge("vw_time_dilation",
          "World seconds per wall second: below 1 the tick cannot keep up and the world slows "
          "uniformly",
          s.time_dilation);
  w.counter("vw_joins_total", "Sessions welcomed", c.joined);
  w.counter("vw_leaves_total", "Sessions ended by the client (Bye or closed)", c.left);

  w.family("vw_drops_total", "counter", "Sessions dropped by the server, by error code");
  for (std::size_t i = 0; i < c.dropped_by_code.size(); ++i) {
    const auto code = static_cast<proto::ErrorCode>(i);
    w.sample("vw_drops_total", c.dropped_by_code[i], "reason", proto::EnumNameErrorCode(code));
  }

  w.histogram("vw_tick_seconds", "Time of each wake-up of the tick pump (events, steps, flush)",
              s.tick_seconds);
  w.counter("vw_pumps_total", "Wake-ups of the tick pump", s.pumps);
  w.counter("vw_late_ticks_total", "Pumps that started a period or more behind schedule",
            s.late_ticks);
  w.counter("vw_dropped_steps_total", "Steps not run to catch up (over max_catch_up)",
            s.dropped_steps);
  w.counter("vw_steps_total", "World steps run", s.steps);

  w.counter("vw_bytes_in_total", "Bytes received on the game ports (TCP and UDP)", s.bytes_in);
  w.counter("vw_bytes_out_total", "Bytes sent on the game ports (TCP and UDP)", s.bytes_out);
  w.counter("vw_frames_in_total", "TCP frames received by the tick", c.frames_in);
  w.counter("vw_datagrams_in_total", "UDP datagrams received by the tick", c.datagrams_in);
  w.counter("vw_datagrams_out_total", "UDP datagrams sent", s.datagrams_out);
  w.counter("vw_datagrams_send_failed_total", "UDP datagrams not sent (socket buffer full)",
            s.datagrams_send_failed);

  w.family("vw_datagrams_rejected_total", "counter", "UDP datagrams rejected, by reason");
  for (std::size_t i = 0; i < c.datagram_faults.size(); ++i) {
    w.sample("vw_datagrams_rejected_total", c.datagram_faults[i], "reason",
             snake(net::fault_name(static_cast<net::DatagramFault>(i))));
  }
  w.sample("vw_datagrams_rejected_total", c.datagrams_unknown_client, "reason", "unknown_client");
  w.sample("vw_datagrams_rejected_total", s.datagrams_oversize, "reason", "oversize");
  w.sample("vw_datagrams_rejected_total", s.datagrams_inbox_full, "reason", "inbox_full");

  w.family("vw_tokens_refused_total", "counter",
           "Hellos refused for their connect token, by fault");
  for (std::size_t i = 0; i < c.tokens_refused.size(); ++i) {
    w.sample("vw_tokens_refused_total", c.tokens_refused[i], "fault",
             snake(net::fault_name(static_cast<net::TokenFault>(i))));
  }
  w.counter("vw_frames_unauthentic_total", "Sealed TCP frames that failed to open (connection cut)",
            c.frames_unauthentic);
  w.counter("vw_wrong_channel_total", "Messages on the wrong channel (TCP-only by UDP), ignored",
            c.wrong_channel);
  w.counter("vw_challenges_sent_total", "Address-validation Challenges sent", c.challenges_sent);
  w.counter("vw_addresses_validated_total", "UDP addresses validated by a ChallengeResponse",
            c.addresses_validated);
  w.counter("vw_amplification_limited_total",
            "Datagrams not sent to a client that stopped acking (over 3x its bytes in)",
            c.amplification_limited);
  w.counter("vw_connections_refused_total",
            "TCP connections refused at accept (handshake pool or per-address limit)",
            s.connections_refused);
  w.counter("vw_inputs_total", "Inputs received", c.inputs);
  w.family("vw_inputs_rejected_total", "counter",
           "Inputs not applied as sent, by reason (corrected: clamped by the authority)");
  w.sample("vw_inputs_rejected_total", c.inputs_stale, "reason", "stale");
  w.sample("vw_inputs_rejected_total", c.inputs_rate_limited, "reason", "rate_limited");
  w.sample("vw_inputs_rejected_total", c.corrections, "reason", "corrected");
  w.counter("vw_input_flood_errors_total",
            "Non-fatal Error{RateLimited} sent for Inputs over 120 Hz (1/s per client at most)",
            c.input_flood_errors);
  w.counter("vw_commands_total", "Commands received", c.commands);
  w.counter("vw_commands_rejected_total", "Commands rejected", c.commands_rejected);
  w.counter("vw_unknown_messages_total", "Messages of unknown (newer) types, ignored",
            c.unknown_messages);

  w.gauge("vw_interest_seconds", "Interest management in the last tick",
          s.last_phases.interest / 1000.0);
  w.family("vw_interest_seconds_total", "counter", "Interest management, all ticks")
      .sample("vw_interest_seconds_total", s.interest_seconds_total);
  w.gauge("vw_events_seconds", "Handling the network events of the last pump",
          s.events_ms / 1000.0);
  w.gauge("vw_step_seconds", "World step in the last tick", s.last_phases.step / 1000.0);
  w.gauge("vw_snapshots_seconds", "Building snapshots in the last tick",
          s.last_phases.snapshots / 1000.0);
  const double per_client = c.last_tick_clients_sent == 0
                                ? 0.0
                                : static_cast<double>(c.last_tick_bodies_sent) /
                                      static_cast<double>(c.last_tick_clients_sent);
  w.gauge("vw_bodies_sent_per_client", "Pose records per client in the last tick that sent",
          per_client);
  w.counter("vw_bodies_sent_total", "Pose records sent in snapshots, all clients", c.bodies_sent);
  w.counter("vw_snapshot_parts_total", "Snapshot parts sent", c.snapshot_parts);
  w.counter("vw_snapshot_bytes_total", "Snapshot bytes sent (before framing)", c.snapshot_bytes);
  w.counter("vw_snapshots_failed_total", "Snapshots that could not be built", c.snapshots_failed);

  w.gauge("vw_checkpoint_seconds", "Writing the last checkpoint", s.last_checkpoint_ms / 1000.0);
  w.counter("vw_checkpoints_total", "Checkpoints written", s.checkpoints);
  w.counter("vw_checkpoint_failures_total", "Checkpoints that failed", s.checkpoint_failures);

  w.counter("vw_slow_clients_total",
            "Connections closed because their send queue overflowed or a write stalled",
            s.slow_clients);
  w.counter("vw_http_requests_total", "HTTP responses written (this endpoint included)",
            s.http_requests);
  w.counter("vw_http_refused_total",
            "HTTP connections over 256 at once: the oldest still without a request closed, or "
            "the newcomer when none is",
            s.http_refused);
  return w.take() + s.region_metrics;
}

}  // namespace vw::server
