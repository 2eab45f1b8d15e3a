// Server CPU per tick against clients and bodies: the whole tick of ServerCore (inputs applied,
// World::step, snapshots encoded for every client) with no sockets, clients fed as NetEvents.
//   ./build/release/bench/vw_bench --benchmark_filter='ServerTick'
//   VW_BENCH_PHASE_CLOCK=cpu ./build/release/bench/vw_bench ...   (phases in CPU time, below)
// `threads` is the worker pool's size (vwserver --threads), the tick's own thread included.
// Clients run in TCP-only mode here (snapshots as frames; no AEAD per datagram), each sending
// one Input per tick that also acknowledges the previous tick, so deltas have baselines.
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <ctime>
#include <map>
#include <memory>
#include <string_view>
#include <vector>

#include <benchmark/benchmark.h>
#include <spdlog/spdlog.h>

#include "core_join.hpp"
#include "test_channel.hpp"
#include "vw/net/frames.hpp"
#include "vw/server/core.hpp"
#include "vw/world/scenes.hpp"

namespace {

using namespace vw;
using namespace vw::server;

double seconds_now() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}
// VW_BENCH_PHASE_CLOCK=cpu: the phases (inputs_ms, interest_ms, ...) in the tick thread's CPU
// time instead of wall time, so that a loaded machine does not inflate them (threads:1 only: the
// workers' time is not the tick thread's).
bool cpu_phases() {
  const char* c = std::getenv("VW_BENCH_PHASE_CLOCK");
  return c != nullptr && std::string_view(c) == "cpu";
}
double thread_cpu_seconds() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) + static_cast<double>(ts.tv_nsec) * 1e-9;
}

class CountingTransport : public Transport {
 public:
  // The first frame to each connection is its Accept, in the clear: kept for the handshake.
  void send_frame(ConnId conn, SharedBytes framed) override {
    bytes += framed->size();
    if (!first_frame.contains(conn)) first_frame.emplace(conn, *framed);
  }
  void send_snapshot(ConnId, SharedBytes framed) override { bytes += framed->size(); }
  void send_datagram(const UdpEndpoint&, std::vector<std::uint8_t> d) override {
    bytes += d.size();
  }
  void close(ConnId) override { ++closed; }
  std::size_t bytes = 0, closed = 0;
  std::map<ConnId, std::vector<std::uint8_t>> first_frame;
};

void tick_bench(benchmark::State& state, World& world, const scenes::SceneInfo* scene, int clients,
                bool interest, int warmup_ticks = 60, int threads = 1);

void BM_ServerTick(benchmark::State& state) {
  spdlog::set_level(spdlog::level::warn);  // 800 "joined" lines would drown the figures
  World world;
  auto scene = scenes::build_pile(world, static_cast<int>(state.range(1)), 11);
  if (!scene) {
    state.SkipWithError(scene.error().message.c_str());
    return;
  }
  tick_bench(state, world, &*scene, static_cast<int>(state.range(0)), state.range(2) != 0, 60,
             state.range(3) > 0 ? static_cast<int>(state.range(3)) : 1);
}

// The large world (5,000 bodies in nine rooms, mostly at rest; turntables keep a few moving),
// clients spread over its 36 spawn points.
void BM_ServerTickLarge(benchmark::State& state) {
  spdlog::set_level(spdlog::level::warn);
  World world;
  auto scene = scenes::build_large_world(world);
  if (!scene) {
    state.SkipWithError(scene.error().message.c_str());
    return;
  }
  // Four seconds first: the bodies settle and every client has been sent the whole world.
  tick_bench(state, world, &*scene, static_cast<int>(state.range(0)), state.range(1) != 0, 240);
}

// A ServerCore with `clients` bots connected in process (TCP-only, secure handshake done), room
// for `spare` more. Null (and the state skipped with the reason) when it could not be built.
struct BenchServer {
  CountingTransport transport;
  std::unique_ptr<WorkerPool> pool;
  std::unique_ptr<ServerCore> core;
  std::vector<vwtest::ClientChannel> channels;  // by connection id (1..)

  bool start(benchmark::State& state, World& world, const scenes::SceneInfo& scene, int clients,
             bool interest, int threads, int spare = 0) {
    CoreOptions opt;
    // The tick's workers (vwserver --threads): 1 is the tick's thread alone.
    pool = std::make_unique<WorkerPool>(static_cast<std::size_t>(threads));
    opt.workers = pool.get();
    opt.config.tcp_only = true;
    opt.config.max_clients = clients + spare + 1;
    opt.config.timeout = 3600;
    opt.config.interest = interest;
    opt.clock = cpu_phases() ? &thread_cpu_seconds : &seconds_now;
    auto created = ServerCore::create(world, scene, opt, transport);
    if (!created) {
      state.SkipWithError(created.error().message.c_str());
      return false;
    }
    core = std::move(*created);
    channels.resize(static_cast<std::size_t>(clients + spare) + 1);
    for (int c = 1; c <= clients; ++c) {
      if (!connect(c, 0)) {
        state.SkipWithError("a bot was not accepted (no Accept frame)");
        return false;
      }
    }
    return true;
  }
  // Each bot's half of the secure handshake: its Hello carries a key, its frames are sealed.
  bool connect(int c, double now) {
    auto& channel = channels[static_cast<std::size_t>(c)];
    vwtest::connect_in_process(*core, static_cast<ConnId>(c), channel, now);
    const auto& accept = transport.first_frame[static_cast<ConnId>(c)];
    return accept.size() >= net::kFrameHeaderBytes &&
           channel.receive(std::span(accept).subspan(net::kFrameHeaderBytes)) && channel.sealed();
  }
  // One Input from each of bots 1..clients, acknowledging the previous tick: each head circles
  // 10 cm around its spawn, the hands follow.
  void send_inputs(const World& world, const scenes::SceneInfo& scene, int clients,
                   std::uint32_t sequence, double now) {
    for (int c = 1; c <= clients; ++c) {
      net::InputInfo in;
      in.sequence = sequence;
      const float a = 0.01f * static_cast<float>(sequence) + static_cast<float>(c);
      const Vec3 spawn = scene.spawns[static_cast<std::size_t>(c - 1) % scene.spawns.size()].pose.p;
      in.head = Pose::translation(spawn + Vec3(0.1f * std::sin(a), 0, 0.1f * std::cos(a)));
      in.left_hand = Pose::translation(in.head.p + Vec3(-0.2f, -0.4f, -0.2f));
      in.right_hand = Pose::translation(in.head.p + Vec3(0.2f, -0.4f, -0.2f));
      in.ack_tick = static_cast<std::uint32_t>(world.tick());
      NetEvent f;
      f.kind = NetEvent::Kind::Frame;
      f.conn = static_cast<ConnId>(c);
      f.bytes = channels[static_cast<std::size_t>(c)].payload(net::build_input(in));
      core->handle(std::move(f), now);
    }
  }
};

void tick_bench(benchmark::State& state, World& world, const scenes::SceneInfo* scene, int clients,
                bool interest, int warmup_ticks, int threads) {
  BenchServer server;
  if (!server.start(state, world, *scene, clients, interest, threads)) return;
  ServerCore& core = *server.core;
  CountingTransport& transport = server.transport;
  WorkerPool& pool = *server.pool;
  double now = 0;
  const double dt = 1.0 / 60;
  // One second of falling bodies before timing, as in the step benchmark.
  for (int i = 0; i < warmup_ticks; ++i) core.tick(now += dt);
  std::uint32_t sequence = 0;
  transport.bytes = 0;
  double interest_ms = 0, step_ms = 0, snapshots_ms = 0, tick_ms = 0, inputs_ms = 0,
         housekeeping_ms = 0;
  for (auto _ : state) {
    server.send_inputs(world, *scene, clients, ++sequence, now);
    core.tick(now += dt);
    tick_ms += core.phases().total;
    interest_ms += core.phases().interest;
    step_ms += core.phases().step;
    snapshots_ms += core.phases().snapshots;
    inputs_ms += core.phases().inputs;
    housekeeping_ms += core.phases().housekeeping;
  }
  const double ticks = static_cast<double>(state.iterations());
  state.counters["clients"] = static_cast<double>(core.client_count());
  state.counters["kbit_s_per_client"] =
      static_cast<double>(transport.bytes) * 8 * 60 / 1000 / ticks / std::max(1, clients);
  state.counters["dropped"] = static_cast<double>(transport.closed);
  state.counters["interest_ms"] = interest_ms / ticks;
  state.counters["step_ms"] = step_ms / ticks;
  state.counters["moving"] = static_cast<double>(world.moved().size());
  state.counters["snapshots_ms"] = snapshots_ms / ticks;        // interest management included
  state.counters["inputs_ms"] = inputs_ms / ticks;              // judging each client's Input
  state.counters["housekeeping_ms"] = housekeeping_ms / ticks;  // timeouts, closed sessions
  state.counters["threads"] = static_cast<double>(pool.threads());
  // The figure: the whole tick minus the step, per client (wall time, the tick thread).
  state.counters["us_per_client"] = (tick_ms - step_ms) / ticks * 1e3 / std::max(1, clients);
}

// What a join costs at `clients` already in the world (the pile, 1,000 bodies): each iteration
// one more bot connects (its Hello handled: key agreement, avatar added) and the next tick runs
// (the scene commit for the new avatar, the whole catalogue to the newcomer and the catalogue
// change to everyone). Reported per join, against the same tick without a join (tick_ms_no_join).
void BM_ServerJoin(benchmark::State& state) {
  spdlog::set_level(spdlog::level::warn);
  World world;
  auto scene = scenes::build_pile(world, 1000, 11);
  if (!scene) {
    state.SkipWithError(scene.error().message.c_str());
    return;
  }
  const int clients = static_cast<int>(state.range(0));
  BenchServer server;
  if (!server.start(state, world, *scene, clients, true, 1, 1000)) return;
  ServerCore& core = *server.core;
  double now = 0;
  const double dt = 1.0 / 60;
  std::uint32_t sequence = 0;
  // Every bot sends an Input acknowledging the previous tick before each tick, as in ServerTick
  // (without acknowledgements every snapshot would be a full one).
  const auto tick = [&](int bots) {
    server.send_inputs(world, *scene, bots, ++sequence, now);
    core.tick(now += dt);
  };
  for (int i = 0; i < 60; ++i) tick(clients);
  double no_join_ms = 0, no_join_interest_ms = 0;
  for (int i = 0; i < 10; ++i) {
    tick(clients);
    no_join_ms += core.phases().total / 10;
    no_join_interest_ms += core.phases().interest / 10;
  }
  double hello_ms = 0, tick_ms = 0, commit_ms = 0, catalogue_ms = 0, interest_ms = 0;
  std::size_t sent_bytes = 0;
  int next = clients + 1;
  for (auto _ : state) {
    const double h0 = seconds_now();
    if (!server.connect(next++, now)) {
      state.SkipWithError("a joining bot was not accepted (no Accept frame)");
      return;
    }
    hello_ms += (seconds_now() - h0) * 1e3;
    const std::size_t before = server.transport.bytes;
    tick(next - 1);
    sent_bytes += server.transport.bytes - before;
    tick_ms += core.phases().total;
    commit_ms += core.phases().commit;
    catalogue_ms += core.phases().catalogue;
    interest_ms += core.phases().interest;
  }
  const double joins = static_cast<double>(state.iterations());
  state.counters["clients"] = static_cast<double>(core.client_count());
  state.counters["hello_ms"] = hello_ms / joins;          // the Hello: handshake and avatar
  state.counters["tick_ms"] = tick_ms / joins;            // the tick after it, whole
  state.counters["tick_ms_no_join"] = no_join_ms;         // the same tick without a join
  state.counters["commit_ms"] = commit_ms / joins;        // of it, the scene commit
  state.counters["catalogue_ms"] = catalogue_ms / joins;  // of it, catalogue and change
  state.counters["interest_ms"] = interest_ms / joins;    // of it, interest management
  state.counters["interest_ms_no_join"] = no_join_interest_ms;
  state.counters["kbytes_sent"] = static_cast<double>(sent_bytes) / joins / 1e3;
}

}  // namespace

BENCHMARK(BM_ServerJoin)
    ->ArgNames({"clients"})
    ->Args({500})
    ->Args({1000})
    ->Iterations(20)
    ->Unit(benchmark::kMillisecond);

BENCHMARK(BM_ServerTickLarge)
    ->ArgNames({"clients", "interest"})
    ->Args({0, 1})
    ->Args({1, 1})
    ->Args({100, 0})
    ->Args({100, 1})
    ->Args({200, 1})
    ->Iterations(120)
    ->Unit(benchmark::kMillisecond);

BENCHMARK(BM_ServerTick)
    ->ArgNames({"clients", "bodies", "interest", "threads"})
    ->Args({50, 1000, 0, 1})
    ->Args({50, 1000, 1, 1})
    ->Args({100, 1000, 0, 1})
    ->Args({100, 1000, 1, 1})
    ->Args({200, 1000, 0, 1})
    ->Args({200, 1000, 1, 1})
    ->Args({400, 1000, 0, 1})
    ->Args({400, 1000, 1, 1})
    ->Args({800, 1000, 0, 1})
    ->Args({800, 1000, 1, 1})
    ->Args({1000, 1000, 1, 1})
    ->Args({1000, 1000, 1, 2})
    ->Args({100, 100, 0, 1})
    ->Args({100, 100, 1, 1})
    ->Args({100, 5000, 0, 1})
    ->Args({100, 5000, 1, 1})
    ->Iterations(120)
    ->Unit(benchmark::kMillisecond);
