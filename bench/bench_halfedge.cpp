// Half-edge construction and the coherence check on ~1.3M triangles (ico_sphere, 8 subdivisions),
// with a brute-force reference point: the raw cost of one pass over the triangles.
//   ./build/release/bench/vw_bench --benchmark_filter='HalfEdge|CheckMesh|Sweep'
#include <benchmark/benchmark.h>

#include "vw/geometry/halfedge.hpp"
#include "vw/geometry/mass.hpp"
#include "vw/geometry/mesh_check.hpp"
#include "vw/geometry/primitives.hpp"

namespace {

const vw::Mesh& sphere(std::uint32_t subdivisions) {
  static vw::Mesh meshes[9];
  if (meshes[subdivisions].triangles.empty()) {
    meshes[subdivisions] = *vw::primitives::ico_sphere(1.0f, subdivisions);
  }
  return meshes[subdivisions];
}

void set_rate(benchmark::State& state, const vw::Mesh& m) {
  state.counters["triangles"] = static_cast<double>(m.triangles.size());
  state.counters["Mtri/s"] = benchmark::Counter(
      static_cast<double>(m.triangles.size()) * static_cast<double>(state.iterations()) / 1e6,
      benchmark::Counter::kIsRate);
}

// Reference: one pass summing signed volumes, the floor any whole-mesh check pays.
void BM_SweepVolume(benchmark::State& state) {
  const vw::Mesh& m = sphere(static_cast<std::uint32_t>(state.range(0)));
  for (auto _ : state) {
    double v = 0;
    for (const auto& t : m.triangles) {
      v += glm::dot(glm::dvec3(m.vertices[t[0]]),
                    glm::cross(glm::dvec3(m.vertices[t[1]]), glm::dvec3(m.vertices[t[2]])));
    }
    benchmark::DoNotOptimize(v);
  }
  set_rate(state, m);
}
BENCHMARK(BM_SweepVolume)->Arg(6)->Arg(8)->Unit(benchmark::kMillisecond);

void BM_HalfEdgeBuild(benchmark::State& state) {
  const vw::Mesh& m = sphere(static_cast<std::uint32_t>(state.range(0)));
  for (auto _ : state) {
    auto he = vw::HalfEdgeMesh::build(m);
    benchmark::DoNotOptimize(he);
  }
  set_rate(state, m);
}
BENCHMARK(BM_HalfEdgeBuild)->Arg(6)->Arg(8)->Unit(benchmark::kMillisecond);

void BM_CheckMesh(benchmark::State& state) {
  const vw::Mesh& m = sphere(static_cast<std::uint32_t>(state.range(0)));
  for (auto _ : state) {
    auto r = vw::check_mesh(m);
    benchmark::DoNotOptimize(r);
  }
  set_rate(state, m);
}
BENCHMARK(BM_CheckMesh)->Arg(6)->Arg(8)->Unit(benchmark::kMillisecond);

void BM_MassProperties(benchmark::State& state) {
  const vw::Mesh& m = sphere(static_cast<std::uint32_t>(state.range(0)));
  for (auto _ : state) {
    auto r = vw::mass_properties(m);
    benchmark::DoNotOptimize(r);
  }
  set_rate(state, m);
}
BENCHMARK(BM_MassProperties)->Arg(8)->Unit(benchmark::kMillisecond);

void BM_PointInside(benchmark::State& state) {
  const vw::Mesh& m = sphere(static_cast<std::uint32_t>(state.range(0)));
  for (auto _ : state) {
    auto r = vw::point_inside(m, {0.1f, 0.2f, 0.3f});
    benchmark::DoNotOptimize(r);
  }
  set_rate(state, m);
}
BENCHMARK(BM_PointInside)->Arg(8)->Unit(benchmark::kMillisecond);

}  // namespace
