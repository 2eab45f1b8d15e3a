// vwbots: N full clients in one process for load tests. Each bot walks a circle near its spawn,
// looks around, reaches with its hands, and now and then grabs a nearby body and throws it.
// Bots join at a ramp on one or two I/O threads (one context each); the run is bounded by
// --duration. Prints a summary table, writes a JSON report, and exits 1 when a threshold flag is
// broken (each named), 2 on bad arguments.
#include <sys/resource.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <memory>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include "vw/client/connection.hpp"
#include "vw/client/motion.hpp"

namespace {

using namespace std::chrono_literals;
using vw::client::Connection;
using vw::client::IoContext;

struct Args {
  std::string server = "127.0.0.1:7777";
  int bots = 10;
  double duration = 10;
  double rate = 60;
  double ramp = -1;  // default: 100 joins per second, at most half the duration
  int threads = 1;
  std::string report;
  bool tcp_only = false;
  std::optional<double> max_p99_ms, max_kbps, min_snapshot_rate;
  std::optional<int> max_drops;
};

enum class Grab : std::uint8_t { Idle, Reaching, Holding, Returning };

struct Bot {
  int index = 0;
  std::unique_ptr<Connection> conn;
  std::shared_ptr<vw::client::ScriptedMotion> motion;
  std::int64_t start_at_us = 0;
  bool started = false, joined = false, dropped = false, failed = false;
  std::int64_t joined_us = 0, ended_us = 0, connect_started_us = 0;
  std::string error;
  vw::client::SessionStats stats;
  std::uint64_t commands_rejected = 0, corrections = 0;
  // The grab-and-throw script.
  Grab grab = Grab::Idle;
  std::int64_t grab_since_us = 0, next_grab_us = 0;
  std::uint64_t target = 0;
  vw::Vec3 target_pos{0};
};

double seconds(std::int64_t us) {
  return static_cast<double>(us) * 1e-6;
}

// Runs on the bot's I/O thread at its input rate.
void bot_tick(Bot& b, Connection& c, std::int64_t now) {
  auto& s = c.session();
  for (const auto& e : s.take_events()) {
    if (e.kind == vw::client::EventKind::ServerError && e.code == vw::proto::ErrorCode::Rejected) {
      ++b.commands_rejected;
    }
    if (e.kind == vw::client::EventKind::Corrected) ++b.corrections;
  }
  const vw::Pose head = s.avatar_pose().head;
  const double t = seconds(now - b.grab_since_us);
  switch (b.grab) {
    case Grab::Idle: {
      if (now < b.next_grab_us) break;
      b.next_grab_us = now + 3'000'000 + (b.index % 7) * 300'000;
      // The nearest dynamic body within a metre of the head.
      float best = 1.0f;
      for (const auto& [id, m] : s.models()) {
        if (m.kind != vw::proto::ModelKind::Dynamic) continue;
        auto p = s.latest_pose(id);
        if (!p) continue;
        const float d = glm::length(p->p - head.p);
        if (d < best) {
          best = d;
          b.target = id;
          b.target_pos = p->p;
        }
      }
      if (best < 1.0f) {
        b.grab = Grab::Reaching;
        b.grab_since_us = now;
      }
      break;
    }
    case Grab::Reaching:
      b.motion->set_reach(b.target_pos, static_cast<float>(t / 0.6));
      if (t >= 0.6) {
        s.grab(vw::proto::Hand::Right, b.target, now);
        b.grab = Grab::Holding;
        b.grab_since_us = now;
      }
      break;
    case Grab::Holding: {
      const vw::Vec3 lift = b.target_pos + vw::Vec3(0, 0.3f * static_cast<float>(t / 0.8), 0);
      b.motion->set_reach(lift, 1.0f);
      if (t >= 0.8) {
        const vw::Vec3 fwd = head.apply_direction({0, 0, -1});
        s.release(vw::proto::Hand::Right, 3.0f * fwd + vw::Vec3(0, 2, 0), now);
        b.target_pos = lift;
        b.grab = Grab::Returning;
        b.grab_since_us = now;
      }
      break;
    }
    case Grab::Returning:
      b.motion->set_reach(b.target_pos, std::max(0.0f, 1.0f - static_cast<float>(t / 0.5)));
      if (t >= 0.5) b.grab = Grab::Idle;
      break;
  }
}

void raise_fd_limit(std::size_t wanted) {
  rlimit r{};
  if (getrlimit(RLIMIT_NOFILE, &r) != 0) return;
  if (r.rlim_cur >= wanted) return;
  r.rlim_cur = std::min<rlim_t>(r.rlim_max, wanted);
  setrlimit(RLIMIT_NOFILE, &r);
}

struct Summary {
  int joined = 0, dropped = 0, failed = 0;
  std::uint64_t errors = 0, corrections = 0, commands = 0, rejected = 0;
  double snap_mean = 0, snap_min = 0, snap_max = 0;
  double down_mean = 0, down_max = 0, up_mean = 0, up_max = 0;
  vw::client::AgeHistogram ages;
};

double active_seconds(const Bot& b) {
  if (!b.joined) return 0;
  return std::max(1e-3, seconds(b.ended_us - b.joined_us));
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"vwbots: many scripted clients in one process, for load tests"};
  Args a;
  app.add_option("--server", a.server, "Server HOST:PORT (default 127.0.0.1:7777)");
  app.add_option("--bots", a.bots, "Number of bots (1..2000)")->required();
  app.add_option("--duration", a.duration, "Seconds the run lasts, ramp included")->required();
  app.add_option("--rate", a.rate, "Input rate per bot in Hz (1..120, default 60)");
  app.add_option("--ramp", a.ramp,
                 "Seconds over which bots join (default bots/100, <= duration/2)");
  app.add_option("--threads", a.threads, "I/O threads, one context each (1 or 2, default 1)");
  app.add_option("--report", a.report, "Write the JSON report to this file");
  app.add_flag("--tcp-only", a.tcp_only, "Snapshots and inputs over TCP");
  app.add_option("--max-p99-ms", a.max_p99_ms, "Fail when the pose age p99 exceeds this (ms)");
  app.add_option("--max-kbps", a.max_kbps, "Fail when a bot's downstream exceeds this (kbit/s)");
  app.add_option("--max-drops", a.max_drops, "Fail when more bots than this dropped or failed");
  app.add_option("--min-snapshot-rate", a.min_snapshot_rate,
                 "Fail when a joined bot completed fewer snapshot ticks per second");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : 2;
  }
  auto bad = [](const std::string& m) {
    std::cerr << "vwbots: " << m << "\n";
    return 2;
  };
  auto addr = vw::client::ServerAddress::parse(a.server);
  if (!addr) return bad(addr.error().message);
  if (a.bots < 1 || a.bots > 2000) return bad("--bots must be in 1..2000");
  if (!(a.duration > 0 && a.duration <= 86400)) return bad("--duration must be in (0, 86400] s");
  if (!(a.rate >= 1 && a.rate <= 120)) return bad("--rate must be in [1, 120] Hz");
  if (a.threads < 1 || a.threads > 2) return bad("--threads must be 1 or 2");
  if (a.ramp < 0) a.ramp = std::min(a.duration / 2, a.bots / 100.0);
  if (!(a.ramp >= 0 && a.ramp < a.duration)) return bad("--ramp must be in [0, duration)");
  if (a.max_drops && *a.max_drops < 0) return bad("--max-drops must be >= 0");

  raise_fd_limit(static_cast<std::size_t>(a.bots) * 2 + 64);

  auto cache = std::make_shared<vw::client::MeshCache>();
  std::vector<std::unique_ptr<IoContext>> ios;
  for (int i = 0; i < a.threads; ++i) ios.push_back(std::make_unique<IoContext>());
  std::vector<Bot> bots(static_cast<std::size_t>(a.bots));
  const std::int64_t t0 = Connection::now_us();
  const std::int64_t end = t0 + static_cast<std::int64_t>(a.duration * 1e6);
  for (int i = 0; i < a.bots; ++i) {
    Bot& b = bots[static_cast<std::size_t>(i)];
    b.index = i;
    b.start_at_us = t0 + static_cast<std::int64_t>(a.ramp * 1e6 * i / a.bots);
  }

  // One loop per thread over its bots (i % threads): start those due, run I/O, note joins and
  // ends. Bounded by the run's end.
  auto run_thread = [&](int th) {
    IoContext& io = *ios[static_cast<std::size_t>(th)];
    for (;;) {
      const std::int64_t now = Connection::now_us();
      if (now >= end) break;
      for (int i = th; i < a.bots; i += a.threads) {
        Bot& b = bots[static_cast<std::size_t>(i)];
        if (!b.started && now >= b.start_at_us) {
          b.started = true;
          b.connect_started_us = now;
          vw::client::ClientOptions o;
          o.name = "bot-" + std::to_string(i);
          o.tcp_only = a.tcp_only;
          o.input_rate_hz = a.rate;
          o.interpolate = false;  // bots do not render: no jitter buffer (memory)
          o.history_ticks = 32;
          o.handshake_timeout_us = 10'000'000;
          b.conn = std::make_unique<Connection>(io, *addr, o, cache);
          b.conn->set_on_tick([&b](Connection& c, std::int64_t t) {
            if (!b.motion) {
              b.motion = std::make_shared<vw::client::ScriptedMotion>(
                  c.session().spawn(), static_cast<std::uint64_t>(b.index) * 7919 + 1);
              c.session().set_pose_source(b.motion);
            }
            bot_tick(b, c, t);
          });
          b.conn->start();
        }
        if (!b.conn || b.ended_us) continue;
        auto& s = b.conn->session();
        if (!b.joined && s.streaming()) {
          b.joined = true;
          b.joined_us = now;
        }
        if (s.closed()) {
          b.ended_us = now;
          b.error = s.close_reason();
          (b.joined ? b.dropped : b.failed) = true;
          b.stats = s.stats();
        }
      }
      io.run_for(std::chrono::milliseconds(10));
    }
  };
  std::vector<std::thread> workers;
  for (int th = 1; th < a.threads; ++th) workers.emplace_back(run_thread, th);
  run_thread(0);
  for (auto& w : workers) w.join();

  // The end: every live bot says Bye; the contexts run until the Byes are out (bounded).
  const std::int64_t stop = Connection::now_us();
  for (auto& b : bots) {
    if (!b.conn || b.ended_us) continue;
    auto& s = b.conn->session();
    if (!b.joined && s.streaming()) {
      b.joined = true;
      b.joined_us = stop;
    }
    b.ended_us = stop;
    if (!b.joined) {
      b.failed = true;
      b.error = s.closed() ? s.close_reason()
                           : std::string("not streaming by the end (") +
                                 vw::client::state_name(s.state()) + ")";
    }
    b.stats = s.stats();
    for (const auto& e : s.take_events()) {
      if (e.kind == vw::client::EventKind::Corrected) ++b.corrections;
      if (e.kind == vw::client::EventKind::ServerError &&
          e.code == vw::proto::ErrorCode::Rejected) {
        ++b.commands_rejected;
      }
    }
    b.conn->close("load test over");
  }
  for (int round = 0; round < 100; ++round) {
    bool open = false;
    for (auto& io : ios) io->run_for(5ms);
    for (auto& b : bots) open = open || (b.conn && !b.conn->closed());
    if (!open) break;
  }
  bots.front().conn.reset();  // (the rest are released below, after the report)

  // ---- figures ----
  Summary sm;
  sm.snap_min = 1e300;
  nlohmann::ordered_json per_bot = nlohmann::json::array();
  for (const auto& b : bots) {
    const double secs = active_seconds(b);
    const double snaps = b.joined ? static_cast<double>(b.stats.ticks_completed) / secs : 0;
    const double down = b.joined ? static_cast<double>(b.stats.bytes_down) * 8 / 1000 / secs : 0;
    const double up = b.joined ? static_cast<double>(b.stats.bytes_up) * 8 / 1000 / secs : 0;
    if (b.joined) {
      ++sm.joined;
      sm.snap_mean += snaps;
      sm.snap_min = std::min(sm.snap_min, snaps);
      sm.snap_max = std::max(sm.snap_max, snaps);
      sm.down_mean += down;
      sm.down_max = std::max(sm.down_max, down);
      sm.up_mean += up;
      sm.up_max = std::max(sm.up_max, up);
    }
    sm.dropped += b.dropped;
    sm.failed += b.failed;
    sm.errors += b.stats.errors;
    sm.corrections += b.stats.corrections;
    sm.commands += b.stats.commands_sent;
    sm.rejected += b.commands_rejected;
    sm.ages.merge(b.stats.pose_age);
    per_bot.push_back(
        {{"index", b.index},
         {"name", "bot-" + std::to_string(b.index)},
         {"joined", b.joined},
         {"dropped", b.dropped},
         {"failed", b.failed},
         {"error", b.error},
         {"join_ms", b.joined ? seconds(b.joined_us - b.connect_started_us) * 1e3 : 0},
         {"snapshots_per_s", snaps},
         {"snapshot_parts", b.stats.snapshot_parts},
         {"pose_age_ms",
          {{"p50", b.stats.pose_age.percentile(50)},
           {"p95", b.stats.pose_age.percentile(95)},
           {"p99", b.stats.pose_age.percentile(99)}}},
         {"kbps_down", down},
         {"kbps_up", up},
         {"corrections", b.stats.corrections},
         {"errors", b.stats.errors},
         {"commands_sent", b.stats.commands_sent},
         {"commands_rejected", b.commands_rejected}});
  }
  if (sm.joined > 0) {
    sm.snap_mean /= sm.joined;
    sm.down_mean /= sm.joined;
    sm.up_mean /= sm.joined;
  } else {
    sm.snap_min = 0;
  }

  std::vector<std::string> violations;
  if (a.max_p99_ms && sm.ages.percentile(99) > *a.max_p99_ms) {
    violations.push_back("--max-p99-ms " + std::to_string(*a.max_p99_ms) + ": pose age p99 was " +
                         std::to_string(sm.ages.percentile(99)) + " ms");
  }
  if (a.max_kbps && sm.down_max > *a.max_kbps) {
    violations.push_back("--max-kbps " + std::to_string(*a.max_kbps) +
                         ": the busiest bot received " + std::to_string(sm.down_max) + " kbit/s");
  }
  if (a.max_drops && sm.dropped + sm.failed > *a.max_drops) {
    violations.push_back("--max-drops " + std::to_string(*a.max_drops) + ": " +
                         std::to_string(sm.dropped) + " dropped and " + std::to_string(sm.failed) +
                         " failed to join");
  }
  if (a.min_snapshot_rate && (sm.joined == 0 || sm.snap_min < *a.min_snapshot_rate)) {
    violations.push_back("--min-snapshot-rate " + std::to_string(*a.min_snapshot_rate) +
                         ": the slowest bot completed " + std::to_string(sm.snap_min) +
                         " snapshots/s");
  }

  nlohmann::ordered_json report;
  report["server"] = addr->str();
  report["bots"] = a.bots;
  report["duration_s"] = a.duration;
  report["rate_hz"] = a.rate;
  report["ramp_s"] = a.ramp;
  report["threads"] = a.threads;
  report["tcp_only"] = a.tcp_only;
  report["joined"] = sm.joined;
  report["dropped"] = sm.dropped;
  report["failed"] = sm.failed;
  report["errors"] = sm.errors;
  report["corrections"] = sm.corrections;
  report["commands_sent"] = sm.commands;
  report["commands_rejected"] = sm.rejected;
  report["snapshots_per_s"] = {{"mean", sm.snap_mean}, {"min", sm.snap_min}, {"max", sm.snap_max}};
  report["pose_age_ms"] = {{"p50", sm.ages.percentile(50)},
                           {"p95", sm.ages.percentile(95)},
                           {"p99", sm.ages.percentile(99)},
                           {"max", sm.ages.max_ms()},
                           {"samples", sm.ages.count()}};
  report["kbps_down"] = {{"mean", sm.down_mean}, {"max", sm.down_max}};
  report["kbps_up"] = {{"mean", sm.up_mean}, {"max", sm.up_max}};
  report["violations"] = violations;
  report["passed"] = violations.empty();
  report["per_bot"] = per_bot;

  std::printf("vwbots: %d bots against %s for %.1f s (ramp %.1f s, %.0f Hz inputs, %s)\n", a.bots,
              addr->str().c_str(), a.duration, a.ramp, a.rate, a.tcp_only ? "TCP only" : "UDP");
  std::printf("  %-22s %s\n", "metric", "value");
  std::printf("  %-22s %d / %d\n", "joined", sm.joined, a.bots);
  std::printf("  %-22s %d\n", "dropped", sm.dropped);
  std::printf("  %-22s %d\n", "failed to join", sm.failed);
  std::printf("  %-22s mean %.1f  min %.1f  max %.1f\n", "snapshots/s", sm.snap_mean, sm.snap_min,
              sm.snap_max);
  std::printf("  %-22s p50 %.2f  p95 %.2f  p99 %.2f  max %.2f  (%llu samples)\n", "pose age ms",
              sm.ages.percentile(50), sm.ages.percentile(95), sm.ages.percentile(99),
              sm.ages.max_ms(), static_cast<unsigned long long>(sm.ages.count()));
  std::printf("  %-22s mean %.1f  max %.1f\n", "kbit/s down per bot", sm.down_mean, sm.down_max);
  std::printf("  %-22s mean %.1f  max %.1f\n", "kbit/s up per bot", sm.up_mean, sm.up_max);
  std::printf("  %-22s %llu\n", "corrections", static_cast<unsigned long long>(sm.corrections));
  std::printf("  %-22s %llu (%llu commands, %llu refused)\n", "server errors",
              static_cast<unsigned long long>(sm.errors),
              static_cast<unsigned long long>(sm.commands),
              static_cast<unsigned long long>(sm.rejected));
  int shown = 0;
  for (const auto& b : bots) {
    if ((b.dropped || b.failed) && shown++ < 5) {
      std::printf("  bot-%d %s: %s\n", b.index, b.dropped ? "dropped" : "failed", b.error.c_str());
    }
  }
  if (!a.report.empty()) {
    std::ofstream out(a.report);
    out << report.dump(2) << "\n";
    if (!out) {
      std::cerr << "vwbots: --report " << a.report << ": cannot write the file\n";
      return 1;
    }
  }
  for (const auto& v : violations) std::printf("vwbots: threshold broken: %s\n", v.c_str());
  bots.clear();
  for (auto& io : ios) io->poll();
  return violations.empty() ? 0 : 1;
}
