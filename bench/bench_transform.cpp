// Transforming vertices by a pose, three ways side by side in one run, and pose composition.
//   ./build/release/bench/vw_bench --benchmark_filter='Transform|Compose'
#include <random>
#include <vector>

#include <benchmark/benchmark.h>
#include <glm/gtc/quaternion.hpp>

#include "vw/geometry/glm_interop.hpp"
#include "vw/geometry/pose.hpp"
#include "vw/geometry/transform.hpp"

namespace {

constexpr std::size_t kVertices = 1'000'000;

std::vector<vw::Vec3> random_points(std::size_t n) {
  std::mt19937 rng(42);
  std::uniform_real_distribution<float> u(-10.0f, 10.0f);
  std::vector<vw::Vec3> out(n);
  for (auto& p : out) p = {u(rng), u(rng), u(rng)};
  return out;
}

vw::Pose test_pose() {
  return {*vw::from_axis_angle({0.3f, 1.0f, -0.2f}, 0.7f), {1.0f, 2.0f, -3.0f}};
}

void BM_TransformQuaternion(benchmark::State& state) {
  const auto in = random_points(kVertices);
  std::vector<vw::Vec3> out(in.size());
  const vw::Pose pose = test_pose();
  for (auto _ : state) {
    for (std::size_t i = 0; i < in.size(); ++i) out[i] = pose.apply(in[i]);
    benchmark::DoNotOptimize(out.data());
    benchmark::ClobberMemory();
  }
  state.SetItemsProcessed(static_cast<int64_t>(state.iterations() * in.size()));
}

void BM_TransformMatrix4(benchmark::State& state) {
  const auto in = random_points(kVertices);
  std::vector<vw::Vec3> out(in.size());
  const vw::Mat4 m = test_pose().matrix();
  for (auto _ : state) {
    for (std::size_t i = 0; i < in.size(); ++i) out[i] = vw::Vec3(m * vw::Vec4(in[i], 1.0f));
    benchmark::DoNotOptimize(out.data());
    benchmark::ClobberMemory();
  }
  state.SetItemsProcessed(static_cast<int64_t>(state.iterations() * in.size()));
}

// The matrix built once per pose and applied as 3x3 + translation: what a renderer's T_rb does.
void BM_TransformMatrix3(benchmark::State& state) {
  const auto in = random_points(kVertices);
  std::vector<vw::Vec3> out(in.size());
  const vw::Pose pose = test_pose();
  for (auto _ : state) {
    const vw::Mat3 r = vw::to_matrix(pose.q);
    for (std::size_t i = 0; i < in.size(); ++i) out[i] = r * in[i] + pose.p;
    benchmark::DoNotOptimize(out.data());
    benchmark::ClobberMemory();
  }
  state.SetItemsProcessed(static_cast<int64_t>(state.iterations() * in.size()));
}

void BM_TransformGlmQuat(benchmark::State& state) {
  const auto in = random_points(kVertices);
  std::vector<vw::Vec3> out(in.size());
  const vw::Pose pose = test_pose();
  const glm::quat g = vw::to_glm(pose.q);
  for (auto _ : state) {
    for (std::size_t i = 0; i < in.size(); ++i) out[i] = g * in[i] + pose.p;
    benchmark::DoNotOptimize(out.data());
    benchmark::ClobberMemory();
  }
  state.SetItemsProcessed(static_cast<int64_t>(state.iterations() * in.size()));
}

void BM_TransformSandwich(benchmark::State& state) {
  const auto in = random_points(kVertices);
  std::vector<vw::Vec3> out(in.size());
  const vw::Pose pose = test_pose();
  for (auto _ : state) {
    for (std::size_t i = 0; i < in.size(); ++i)
      out[i] = vw::rotate_sandwich(pose.q, in[i]) + pose.p;
    benchmark::DoNotOptimize(out.data());
    benchmark::ClobberMemory();
  }
  state.SetItemsProcessed(static_cast<int64_t>(state.iterations() * in.size()));
}

void BM_ComposePose(benchmark::State& state) {
  std::vector<vw::Pose> chain(1024);
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> u(-1.0f, 1.0f);
  for (auto& p : chain)
    p = {*vw::from_axis_angle({u(rng), u(rng), u(rng) + 2}, u(rng)), {u(rng), u(rng), u(rng)}};
  for (auto _ : state) {
    vw::Pose acc;
    for (const auto& p : chain) acc = acc * p;
    benchmark::DoNotOptimize(acc);
  }
  state.SetItemsProcessed(static_cast<int64_t>(state.iterations() * chain.size()));
}

void BM_ComposeMatrix4(benchmark::State& state) {
  std::vector<vw::Mat4> chain(1024);
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> u(-1.0f, 1.0f);
  for (auto& m : chain)
    m = vw::Pose{*vw::from_axis_angle({u(rng), u(rng), u(rng) + 2}, u(rng)),
                 {u(rng), u(rng), u(rng)}}
            .matrix();
  for (auto _ : state) {
    vw::Mat4 acc(1.0f);
    for (const auto& m : chain) acc = acc * m;
    benchmark::DoNotOptimize(acc);
  }
  state.SetItemsProcessed(static_cast<int64_t>(state.iterations() * chain.size()));
}

}  // namespace

BENCHMARK(BM_TransformQuaternion)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_TransformSandwich)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_TransformMatrix4)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_TransformMatrix3)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_TransformGlmQuat)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_ComposePose);
BENCHMARK(BM_ComposeMatrix4);
