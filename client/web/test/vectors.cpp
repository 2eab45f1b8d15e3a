// Test vectors for the web client's decoder, from the C++ encoder (net/snapshot.hpp): a session of
// snapshots of random bodies, the first full, the rest deltas against an acknowledged tick, as
// JSON: the codec, each part's envelope fields (data as hex) and, per complete tick, the poses a
// C++ SnapshotReceiver decodes (exact floats, %.9g). `vw_web_vectors [SEED] [exact|quantised]
// [BODIES]` (300 bodies unless given; bench.mjs asks for 1,000). `vw_web_vectors asof`: three
// bodies over three ticks (Welcome.snapshot_as_of), one deferred while a newer tick's pose of it
// is unacknowledged and one back at its baseline pose (Snapshot.repeated), with the x each body
// shows per tick for an as-of C++ receiver and for one without it.
#include <cstdio>
#include <cstdlib>
#include <random>
#include <string>
#include <vector>

#include "vw/geometry/quaternion.hpp"
#include "vw/net/frames.hpp"
#include "vw/net/snapshot.hpp"

namespace {

std::string hex(const flatbuffers::Vector<std::uint8_t>* v) {
  std::string s;
  if (!v) return s;
  for (std::uint8_t b : *v) {
    s += "0123456789abcdef"[b >> 4];
    s += "0123456789abcdef"[b & 15];
  }
  return s;
}

std::string uints(const flatbuffers::Vector<std::uint32_t>* v) {
  std::string s;
  if (!v) return s;
  for (std::uint32_t x : *v) s += (s.empty() ? "" : ",") + std::to_string(x);
  return s;
}

int as_of_vectors() {
  const vw::net::PoseCodecConfig codec;
  vw::net::SnapshotSender sender({.codec = codec, .repeat_baseline = true});
  vw::net::SnapshotReceiver as_of({.codec = codec, .as_of = true}), old({.codec = codec});
  const auto at = [](std::uint32_t e, float x) {
    return vw::net::EntityPose{e, vw::Pose::translation({x, 1.0f, float(e)})};
  };
  // Per tick: the poses in priority order, at most two listed.
  const std::vector<std::vector<vw::net::EntityPose>> ticks = {
      {at(0, 0), at(1, 0), at(2, 0)},
      {at(0, 0.1f), at(2, 1), at(1, 0.1f)},   // 1 deferred; tick 2 is never acknowledged
      {at(2, 0), at(1, 0.2f), at(0, 0.2f)}};  // 2 back (repeated), 0 deferred
  std::printf(
      "{\"codec\":{\"world_min\":[%.9g,%.9g,%.9g],\"position_step\":%.9g,"
      "\"position_bits\":%d,\"rotation_bits\":%d,\"exact\":false},\"ticks\":[",
      double(codec.world_min.x), double(codec.world_min.y), double(codec.world_min.z),
      double(codec.position_step), codec.position_bits, codec.rotation_bits);
  for (std::uint32_t tick = 1; tick <= ticks.size(); ++tick) {
    auto parts = sender.encode(tick, 1000000ull + tick * 16667ull, ticks[tick - 1], 1164,
                               {.max_bodies = tick == 1 ? 3u : 2u});
    if (!parts) {
      std::fprintf(stderr, "vw_web_vectors: %s\n", parts.error().message.c_str());
      return 1;
    }
    std::printf("%s{\"tick\":%u,\"parts\":[", tick > 1 ? "," : "", tick);
    for (std::size_t i = 0; i < parts->size(); ++i) {
      const auto* s =
          flatbuffers::GetRoot<vw::proto::Envelope>((*parts)[i].data())->message_as_Snapshot();
      std::printf(
          "%s{\"tick\":%u,\"baseline_tick\":%u,\"server_time_us\":%llu,\"part\":%u,"
          "\"part_count\":%u,\"body_count\":%u,\"data\":\"%s\",\"repeated\":[%s]}",
          i ? "," : "", s->tick(), s->baseline_tick(),
          static_cast<unsigned long long>(s->server_time_us()), s->part(), s->part_count(),
          s->body_count(), hex(s->data()).c_str(), uints(s->repeated()).c_str());
      as_of.apply(*s);
      old.apply(*s);
    }
    std::printf("],\"as_of\":[%.9g,%.9g,%.9g],\"old\":[%.9g,%.9g,%.9g]}",
                double(as_of.pose(0)->p.x), double(as_of.pose(1)->p.x), double(as_of.pose(2)->p.x),
                double(old.pose(0)->p.x), double(old.pose(1)->p.x), double(old.pose(2)->p.x));
    if (tick == 1) sender.acknowledge(tick);
  }
  std::printf("]}\n");
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc > 1 && std::string(argv[1]) == "asof") return as_of_vectors();
  const unsigned seed = argc > 1 ? static_cast<unsigned>(std::strtoul(argv[1], nullptr, 10)) : 1;
  vw::net::PoseCodecConfig codec;
  codec.exact = argc > 2 && std::string(argv[2]) == "exact";
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> pos(-50.0f, 50.0f), small(-0.02f, 0.02f), unit(-1, 1);
  const std::uint32_t kBodies =
      argc > 3 ? static_cast<std::uint32_t>(std::strtoul(argv[3], nullptr, 10)) : 300;
  if (kBodies == 0 || kBodies > 100000) {
    std::fprintf(stderr, "vw_web_vectors: BODIES must be 1..100000 (got '%s')\n", argv[3]);
    return 2;
  }
  std::vector<vw::net::EntityPose> poses(kBodies);
  for (std::uint32_t e = 0; e < kBodies; ++e) {
    vw::Quat q{unit(rng), unit(rng), unit(rng), unit(rng)};
    poses[e] = {e * 3, {*vw::normalize(q), {pos(rng), pos(rng), pos(rng)}}};
  }
  vw::net::SnapshotSender sender({.codec = codec});
  vw::net::SnapshotReceiver receiver({.codec = codec});
  std::printf(
      "{\"codec\":{\"world_min\":[%.9g,%.9g,%.9g],\"position_step\":%.9g,"
      "\"position_bits\":%d,\"rotation_bits\":%d,\"exact\":%s},\"ticks\":[",
      double(codec.world_min.x), double(codec.world_min.y), double(codec.world_min.z),
      double(codec.position_step), codec.position_bits, codec.rotation_bits,
      codec.exact ? "true" : "false");
  for (std::uint32_t tick = 1; tick <= 12; ++tick) {
    // Some bodies move a little (small deltas), a few jump (absolute classes), one in ten turns.
    for (auto& p : poses) {
      const float r = std::uniform_real_distribution<float>(0, 1)(rng);
      if (r < 0.3f) p.pose.p += vw::Vec3{small(rng), small(rng), small(rng)};
      if (r > 0.95f) p.pose.p = {pos(rng), pos(rng), pos(rng)};
      if (r > 0.9f) {
        vw::Quat q{unit(rng), unit(rng), unit(rng), unit(rng)};
        p.pose.q = *vw::normalize(q);
      }
    }
    auto parts = sender.encode(tick, 1000000ull + tick * 16667ull, poses, 1164);
    if (!parts) {
      std::fprintf(stderr, "vw_web_vectors: %s\n", parts.error().message.c_str());
      return 1;
    }
    std::printf("%s{\"tick\":%u,\"parts\":[", tick > 1 ? "," : "", tick);
    for (std::size_t i = 0; i < parts->size(); ++i) {
      const auto* env = flatbuffers::GetRoot<vw::proto::Envelope>((*parts)[i].data());
      const auto* s = env->message_as_Snapshot();
      std::printf(
          "%s{\"tick\":%u,\"baseline_tick\":%u,\"server_time_us\":%llu,\"part\":%u,"
          "\"part_count\":%u,\"body_count\":%u,\"data\":\"%s\"}",
          i ? "," : "", s->tick(), s->baseline_tick(),
          static_cast<unsigned long long>(s->server_time_us()), s->part(), s->part_count(),
          s->body_count(), hex(s->data()).c_str());
      receiver.apply(*s);
    }
    std::printf("],\"poses\":[");
    bool first = true;
    for (const auto& p : poses) {
      const auto got = receiver.pose(p.entity);
      if (!got) continue;
      std::printf("%s[%u,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g]", first ? "" : ",", p.entity,
                  double(got->q.a), double(got->q.b), double(got->q.c), double(got->q.d),
                  double(got->p.x), double(got->p.y), double(got->p.z));
      first = false;
    }
    std::printf("]}");
    // Acknowledge every other tick, so deltas run against older baselines too.
    if (tick % 2 == 1) sender.acknowledge(tick);
  }
  std::printf("]}\n");
  return 0;
}
