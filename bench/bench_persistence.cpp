// Persistence (server/persistence.hpp): the write time of one checkpoint (the writer thread's
// transaction: delete + one prepared INSERT per row + meta, WAL, synchronous=NORMAL), and the
// tick thread's share, capture_state. Figures in docs/OPERATIONS.md.
//
//   build/release/bench/vw_bench --benchmark_filter='BM_Checkpoint|BM_CaptureState'
#include <benchmark/benchmark.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <string>

#include "vw/server/persistence.hpp"
#include "vw/world/scenes.hpp"
#include "vw/world/world.hpp"

namespace {

using namespace vw;
using namespace vw::server;

std::string temp_db() {
  const auto dir =
      std::filesystem::temp_directory_path() / ("vw-bench-persist-" + std::to_string(::getpid()));
  std::filesystem::create_directories(dir);
  return (dir / "bench.db").string();
}

void remove_db(const std::string& path) {
  std::error_code ec;
  std::filesystem::remove_all(std::filesystem::path(path).parent_path(), ec);
}

// rows = 58: the default world's movable models; other counts: a pile of that many bodies.
void capture(int rows, World& world, WorldState& out) {
  if (rows == 58) {
    (void)scenes::build_default_world(world);
  } else {
    (void)scenes::build_pile(world, rows, 7);
  }
  world.step(1.0f / 60);
  capture_state(world, out);
}

// One checkpoint, written synchronously (flush: hand over and wait for the writer's commit).
void BM_Checkpoint(benchmark::State& state) {
  const int rows = static_cast<int>(state.range(0));
  World world;
  WorldState s;
  capture(rows, world, s);
  const std::string path = temp_db();
  double write_ms = 0;
  {
    auto cp = Checkpointer::open(path, "bench", true);
    if (!cp) {
      state.SkipWithError(cp.error().message.c_str());
      return;
    }
    WorldState buf = s;
    for (auto _ : state) {
      buf.bodies = s.bodies;
      if (!(*cp)->flush(buf)) {
        state.SkipWithError("checkpoint failed");
        break;
      }
      write_ms += (*cp)->stats().last_ms;
    }
  }
  remove_db(path);
  state.counters["rows"] = static_cast<double>(s.bodies.size());
  state.counters["write_ms"] = benchmark::Counter(
      write_ms / static_cast<double>(std::max<benchmark::IterationCount>(1, state.iterations())));
  state.SetItemsProcessed(state.iterations() * static_cast<benchmark::IterationCount>(rows));
}
BENCHMARK(BM_Checkpoint)->Arg(58)->Arg(5000)->UseRealTime()->Unit(benchmark::kMillisecond);

// The tick thread's part: copying names, poses, velocities and sleep into the plain struct.
void BM_CaptureState(benchmark::State& state) {
  const int rows = static_cast<int>(state.range(0));
  World world;
  WorldState s;
  capture(rows, world, s);
  for (auto _ : state) {
    capture_state(world, s);
    benchmark::DoNotOptimize(s.bodies.data());
  }
  state.counters["rows"] = static_cast<double>(s.bodies.size());
}
BENCHMARK(BM_CaptureState)->Arg(58)->Arg(5000)->Unit(benchmark::kMicrosecond);

}  // namespace
