// Snapshot bandwidth and cost for the standard networking scene, ours beside naive float poses:
// 901 bodies (a 30 x 30 grid of cubes at 1 m pitch + one pusher), 60 Hz, the pusher crossing
// the grid at 2 m/s; cubes within 0.6 m of it are shoved outwards and turned a little each
// tick, the others sleep. Acks arrive 6 ticks (100 ms) after their tick.
//   ./build/proto/bench/vw_bench --benchmark_filter='Snapshot|NaivePoses|Seal'
// kbit_s counts envelope + datagram header and tag (36 B); kbit_s_wire adds UDP/IPv4 (28 B).
#include <cmath>
#include <cstring>
#include <vector>

#include <benchmark/benchmark.h>

#include "vw/net/datagram.hpp"
#include "vw/net/frames.hpp"
#include "vw/net/snapshot.hpp"

namespace {

using namespace vw::net;

constexpr int kSide = 30;
constexpr std::uint32_t kBodies = kSide * kSide + 1;  // + the pusher, entity 900
constexpr double kHz = 60.0;
constexpr std::uint32_t kTicks = 900;  // 15 s: the pusher crosses the whole grid
constexpr std::uint32_t kAckDelay = 6;
constexpr double kUdpIpBytes = 28;

// Every tick's poses, computed once.
const std::vector<std::vector<EntityPose>>& pusher_scene() {
  static const auto frames = [] {
    std::vector<std::vector<EntityPose>> out;
    std::vector<EntityPose> poses(kBodies);
    for (std::uint32_t e = 0; e < kBodies; ++e) {
      poses[e].entity = e;
      poses[e].pose.p = vw::Vec3{float(e % kSide), 0.25f, float(e / kSide)};
    }
    const float dt = float(1.0 / kHz);
    for (std::uint32_t t = 0; t < kTicks; ++t) {
      vw::Pose& pusher = poses[kBodies - 1].pose;
      pusher.p = vw::Vec3{-1.5f + 2.0f * dt * float(t), 0.5f, 14.7f};
      for (std::uint32_t e = 0; e + 1 < kBodies; ++e) {
        vw::Pose& c = poses[e].pose;
        const float dx = c.p.x - pusher.p.x, dz = c.p.z - pusher.p.z;
        const float d = std::sqrt(dx * dx + dz * dz);
        if (d >= 0.6f) continue;
        const float push = 0.02f / std::max(d, 0.05f);  // outwards, up to 2 cm per tick
        c.p.x += dx * push + 2.0f * dt * 0.5f;
        c.p.z += dz * push;
        c.q = vw::normalize_fast(c.q * vw::from_unit_axis_angle({0, 1, 0}, 0.02f));
      }
      out.push_back(poses);
    }
    return out;
  }();
  return frames;
}

struct Run {
  std::vector<std::vector<std::vector<std::uint8_t>>> parts;  // per tick
  double bytes = 0;                                           // envelopes + 36 B per part
  double datagrams = 0;
  double bodies_sent = 0;
};

// One client's stream over the whole scene.
Run encode_all(const PoseCodecConfig& cfg) {
  SnapshotSender sender({.codec = cfg});
  Run run;
  const auto& frames = pusher_scene();
  for (std::uint32_t t = 1; t <= kTicks; ++t) {
    if (t > kAckDelay) sender.acknowledge(t - kAckDelay);
    auto parts = sender.encode(t, t * 16'667ull, frames[t - 1], kMaxDatagramPayload);
    for (const auto& p : *parts)
      run.bytes += double(p.size() + kDatagramHeaderBytes + kDatagramTagBytes);
    run.datagrams += double(parts->size());
    run.bodies_sent += double(sender.last_stats().sent);
    run.parts.push_back(std::move(*parts));
  }
  return run;
}

void report(benchmark::State& state, double bytes, double datagrams) {
  const double per_tick = bytes / kTicks;
  state.counters["bytes_per_body"] = per_tick / kBodies;
  state.counters["bytes_per_tick"] = per_tick;
  state.counters["kbit_s"] = per_tick * kHz * 8 / 1000;
  state.counters["kbit_s_wire"] = (bytes + datagrams * kUdpIpBytes) / kTicks * kHz * 8 / 1000;
}

// Ours: encode one tick for one client (delta against the acknowledged tick, quantised).
void BM_SnapshotEncodePusherScene(benchmark::State& state) {
  const PoseCodecConfig cfg = default_codec();
  const auto& frames = pusher_scene();
  const Run run = encode_all(cfg);
  SnapshotSender sender({.codec = cfg});
  std::uint32_t t = 0;
  for (auto _ : state) {
    if (t == kTicks) {
      state.PauseTiming();
      sender = SnapshotSender({.codec = cfg});
      t = 0;
      state.ResumeTiming();
    }
    ++t;
    if (t > kAckDelay) sender.acknowledge(t - kAckDelay);
    auto parts = sender.encode(t, t * 16'667ull, frames[t - 1], kMaxDatagramPayload);
    benchmark::DoNotOptimize(parts);
  }
  report(state, run.bytes, run.datagrams);
  state.counters["bodies_sent_per_tick"] = run.bodies_sent / kTicks;
}
BENCHMARK(BM_SnapshotEncodePusherScene)->Unit(benchmark::kMicrosecond);

// The same per client when the server quantises once per tick for all clients (quantise_all).
void BM_SnapshotEncodePusherScenePrequantised(benchmark::State& state) {
  const PoseCodecConfig cfg = default_codec();
  std::vector<std::vector<EntityCode>> codes;
  for (const auto& f : pusher_scene()) codes.push_back(quantise_all(cfg, f));
  SnapshotSender sender({.codec = cfg});
  std::uint32_t t = 0;
  for (auto _ : state) {
    if (t == kTicks) {
      state.PauseTiming();
      sender = SnapshotSender({.codec = cfg});
      t = 0;
      state.ResumeTiming();
    }
    ++t;
    if (t > kAckDelay) sender.acknowledge(t - kAckDelay);
    auto parts = sender.encode(t, t * 16'667ull, std::span<const EntityCode>(codes[t - 1]),
                               kMaxDatagramPayload);
    benchmark::DoNotOptimize(parts);
  }
}
BENCHMARK(BM_SnapshotEncodePusherScenePrequantised)->Unit(benchmark::kMicrosecond);

// Quantising the 901 poses of one tick (once per tick on a server, shared by every client).
void BM_QuantiseAll901(benchmark::State& state) {
  const PoseCodecConfig cfg = default_codec();
  const auto& frame = pusher_scene().front();
  for (auto _ : state) benchmark::DoNotOptimize(quantise_all(cfg, frame));
}
BENCHMARK(BM_QuantiseAll901)->Unit(benchmark::kMicrosecond);

// Ours: open + apply one tick's parts on the client.
void BM_SnapshotDecodePusherScene(benchmark::State& state) {
  const PoseCodecConfig cfg = default_codec();
  const Run run = encode_all(cfg);
  SnapshotReceiver receiver({.codec = cfg});
  std::size_t t = 0;
  for (auto _ : state) {
    if (t == run.parts.size()) {
      state.PauseTiming();
      receiver = SnapshotReceiver({.codec = cfg});
      t = 0;
      state.ResumeTiming();
    }
    for (const auto& p : run.parts[t]) benchmark::DoNotOptimize(receiver.apply_envelope(p));
    ++t;
  }
  report(state, run.bytes, run.datagrams);
}
BENCHMARK(BM_SnapshotDecodePusherScene)->Unit(benchmark::kMicrosecond);

// Ours, the worst tick: a full snapshot of all 901 bodies (no baseline), encode and decode.
void BM_SnapshotFull901(benchmark::State& state) {
  const PoseCodecConfig cfg = default_codec();
  const auto& poses = pusher_scene().front();
  double bytes = 0, datagrams = 0;
  for (auto _ : state) {
    SnapshotSender sender({.codec = cfg});
    SnapshotReceiver receiver({.codec = cfg});
    auto parts = sender.encode(1, 0, poses, kMaxDatagramPayload);
    for (const auto& p : *parts) benchmark::DoNotOptimize(receiver.apply_envelope(p));
    bytes = double(sender.last_stats().bytes + parts->size() * 36);
    datagrams = double(parts->size());
  }
  state.counters["bytes_per_body"] = bytes / kBodies;
  state.counters["bytes"] = bytes;
  state.counters["datagrams"] = datagrams;
}
BENCHMARK(BM_SnapshotFull901)->Unit(benchmark::kMicrosecond);

// Ours, everything moving every tick (a settling pile): the delta form's worst steady case.
void BM_SnapshotAllMoving901(benchmark::State& state) {
  const PoseCodecConfig cfg = default_codec();
  std::vector<std::vector<EntityPose>> frames(120, pusher_scene().front());
  for (std::uint32_t t = 0; t < frames.size(); ++t) {
    for (auto& ep : frames[t]) {
      ep.pose.p.y += 0.01f * float(t);  // 0.6 m/s
      ep.pose.q = vw::from_unit_axis_angle({0, 1, 0}, 0.01f * float(t + ep.entity));
    }
  }
  double bytes = 0, datagrams = 0;
  for (auto _ : state) {
    SnapshotSender sender({.codec = cfg});
    bytes = datagrams = 0;
    for (std::uint32_t t = 1; t <= frames.size(); ++t) {
      if (t > kAckDelay) sender.acknowledge(t - kAckDelay);
      auto parts = sender.encode(t, 0, frames[t - 1], kMaxDatagramPayload);
      if (t > 1) {
        bytes += double(sender.last_stats().bytes + parts->size() * 36);
        datagrams += double(parts->size());
      }
    }
  }
  const double ticks = double(frames.size() - 1);
  state.counters["bytes_per_body"] = bytes / ticks / kBodies;
  state.counters["kbit_s"] = bytes / ticks * kHz * 8 / 1000;
  state.counters["kbit_s_wire"] = (bytes + datagrams * kUdpIpBytes) / ticks * kHz * 8 / 1000;
}
BENCHMARK(BM_SnapshotAllMoving901)->Unit(benchmark::kMillisecond)->Iterations(3);

// Naive: every body every tick, id (4 B) + 7 floats (28 B), packed into 1200-byte datagrams.
void BM_NaivePosesPusherScene(benchmark::State& state) {
  const auto& frames = pusher_scene();
  std::vector<std::uint8_t> buf(kBodies * 32);
  std::uint32_t t = 0;
  for (auto _ : state) {
    const auto& poses = frames[t++ % kTicks];
    std::uint8_t* out = buf.data();
    for (const auto& ep : poses) {
      const float f[7] = {ep.pose.q.a, ep.pose.q.b, ep.pose.q.c, ep.pose.q.d,
                          ep.pose.p.x, ep.pose.p.y, ep.pose.p.z};
      std::memcpy(out, &ep.entity, 4);
      std::memcpy(out + 4, f, 28);
      out += 32;
    }
    benchmark::DoNotOptimize(buf.data());
  }
  const double per_tick = double(kBodies) * 32;
  const double datagrams = std::ceil(per_tick / 1200.0);
  state.counters["bytes_per_body"] = 32;
  state.counters["kbit_s"] = per_tick * kHz * 8 / 1000;
  state.counters["kbit_s_wire"] = (per_tick + datagrams * kUdpIpBytes) * kHz * 8 / 1000;
}
BENCHMARK(BM_NaivePosesPusherScene)->Unit(benchmark::kMicrosecond);

// Sealing and opening one full-size datagram (ChaCha20-Poly1305).
void BM_SealOpenDatagram(benchmark::State& state) {
  const SessionKey key = SessionKey::random();
  const std::vector<std::uint8_t> payload(kMaxDatagramPayload, 0x5a);
  std::uint64_t seq = 0;
  for (auto _ : state) {
    auto d = seal(key, Direction::ServerToClient, 1, seq++, payload);
    auto o = open(key, Direction::ServerToClient, *d);
    benchmark::DoNotOptimize(o);
  }
  state.SetBytesProcessed(static_cast<std::int64_t>(state.iterations() * payload.size()));
}
BENCHMARK(BM_SealOpenDatagram);

}  // namespace
