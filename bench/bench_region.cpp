// Region servers' bus costs (server/src/region/): the latency of a body handoff between two
// regions over a real nats-server on loopback (Offer -> Accept -> Release -> adopted, engines
// and links as a region server runs them, pumped every 1 ms instead of every 16.7 ms tick so
// that the figure is the bus's and the protocol's, not the tick's), and the bytes of a border
// ghost on the bus. Skipped when nats-server is not installed.
//   build/ci/bench/vw_bench --benchmark_filter=Region
#include <algorithm>
#include <chrono>
#include <memory>
#include <vector>

#include <benchmark/benchmark.h>

#include "region/nats_process.hpp"
#include "vw/server/region/link.hpp"

namespace {

using namespace vw::server::region;

struct Region {
  std::unique_ptr<Bus> bus;
  std::unique_ptr<HandoffEngine> engine;
  std::unique_ptr<HandoffLink> link;
};

void BM_RegionHandoffOverNats(benchmark::State& state) {
  vwtest::NatsServer nats;
  if (!vwtest::find_nats_server()) return state.SkipWithError("nats-server is not installed");
  if (const std::string error = nats.start(); !error.empty()) {
    return state.SkipWithError(error.c_str());
  }
  RegionMap map;
  map.path = "bench";
  map.margin = 1.0f;
  map.regions = {{"west", {-10, -10}, {0, 10}}, {"east", {0, -10}, {10, 10}}};
  Region r[2];
  for (std::uint32_t i = 0; i < 2; ++i) {
    BusOptions o;
    o.url = nats.url();
    auto bus = Bus::connect(o);
    if (!bus) return state.SkipWithError(bus.error().message.c_str());
    r[i].bus = std::move(*bus);
    r[i].engine = std::make_unique<HandoffEngine>(map, i, std::vector<std::uint32_t>{0});
    r[i].link = std::make_unique<HandoffLink>(*r[i].bus, map, i);
    if (!r[i].link->start()) return state.SkipWithError("subscribing failed");
  }
  using Clock = std::chrono::steady_clock;
  const auto t0 = Clock::now();
  auto now = [&] { return std::chrono::duration<double>(Clock::now() - t0).count(); };
  std::vector<double> latencies;
  std::uint32_t owner = 0;
  BodyState body;
  for (auto _ : state) {
    // The owner's body steps over the border; the other region adopts it.
    body.pose.p.x = owner == 0 ? 0.1f : -0.1f;
    const std::uint32_t next = 1 - owner;
    const auto start = Clock::now();
    bool adopted = false;
    while (!adopted && Clock::now() - start < std::chrono::seconds(2)) {
      for (std::uint32_t i = 0; i < 2; ++i) {
        std::vector<IndexedBody> owned;
        if (r[i].engine->owns(0)) owned.emplace_back(0, body);
        r[i].engine->tick(now(), owned);
        std::vector<GhostBatch> ghosts;
        r[i].link->pump(*r[i].engine, now(), ghosts);
        for (const auto& a : r[i].engine->take_events().adopted)
          adopted |= i == next && a.first == 0;
      }
      if (!adopted) r[next].bus->wait(0.001);
    }
    if (!adopted) return state.SkipWithError("a handoff did not finish in 2 s");
    latencies.push_back(std::chrono::duration<double>(Clock::now() - start).count());
    state.SetIterationTime(latencies.back());
    owner = next;
  }
  std::sort(latencies.begin(), latencies.end());
  auto at = [&](double q) {
    return latencies.empty()
               ? 0.0
               : latencies[static_cast<std::size_t>(q * static_cast<double>(latencies.size() - 1))];
  };
  state.counters["p50_ms"] = at(0.5) * 1e3;
  state.counters["p99_ms"] = at(0.99) * 1e3;
  state.counters["bus_bytes_per_handoff"] =
      static_cast<double>((r[0].bus->stats().bytes_out + r[1].bus->stats().bytes_out) /
                          std::max<std::size_t>(1, latencies.size()));
}
BENCHMARK(BM_RegionHandoffOverNats)
    ->UseManualTime()
    ->Unit(benchmark::kMillisecond)
    ->Iterations(200);

// A batch of N border bodies as published each tick to a neighbour: bytes per body, and per
// second at 60 Hz for a body that moves (a sleeping one is sent once a second).
void BM_RegionGhostBytes(benchmark::State& state) {
  GhostBatch g;
  g.from = 0;
  g.tick = 1;
  for (std::uint32_t m = 0; m < static_cast<std::uint32_t>(state.range(0)); ++m) {
    BodyState s;
    s.pose.p = {static_cast<float>(m) * 0.1f, 0.5f, 0.0f};
    s.linear = {1.0f, 0.0f, 0.0f};
    g.bodies.emplace_back(m, s);
  }
  std::size_t bytes = 0;
  for (auto _ : state) {
    const auto encoded = encode(g);
    bytes = encoded.size();
    benchmark::DoNotOptimize(encoded.data());
  }
  const double per_body = static_cast<double>(bytes) / static_cast<double>(state.range(0));
  state.counters["bytes_per_body"] = per_body;
  state.counters["moving_body_bytes_per_s"] = per_body * 60;
}
BENCHMARK(BM_RegionGhostBytes)->Arg(1)->Arg(16)->Arg(256);

}  // namespace
