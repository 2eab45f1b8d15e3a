// One simulation step of N bodies falling into a pile in the default room, ours against
// Bullet's btDiscreteDynamicsWorld with the same shapes, masses, materials and rate.
//   ./build/release/bench/vw_bench --benchmark_filter='Step'
// Each run first simulates 1 s (the bodies are falling and landing), then times 2 s of steps.
#include <chrono>
#include <cmath>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <benchmark/benchmark.h>
#include <btBulletDynamicsCommon.h>
#include <glm/geometric.hpp>

#include "vw/server/workers.hpp"
#include "vw/world/scenes.hpp"
#include "vw/world/world.hpp"

namespace {

constexpr float kDt = 1.0f / 60.0f;
constexpr int kWarmupSteps = 60;
constexpr int kTimedSteps = 120;

// The step's phases need a clock; the world owns none (StepProfile).
double now_ms() {
  return std::chrono::duration<double, std::milli>(
             std::chrono::steady_clock::now().time_since_epoch())
      .count();
}

std::unique_ptr<vw::World> our_pile(int bodies) {
  vw::WorldDef def;
  def.clock = now_ms;
  auto w = std::make_unique<vw::World>(def);
  if (!vw::scenes::build_pile(*w, bodies, 7)) return nullptr;
  return w;
}

struct BulletWorld {
  btDefaultCollisionConfiguration config;
  btCollisionDispatcher dispatcher{&config};
  btDbvtBroadphase broadphase;
  btSequentialImpulseConstraintSolver solver;
  btDiscreteDynamicsWorld world{&dispatcher, &broadphase, &solver, &config};
  std::vector<std::unique_ptr<btCollisionShape>> shapes;
  std::vector<std::unique_ptr<btDefaultMotionState>> states;
  std::vector<std::unique_ptr<btRigidBody>> bodies;

  ~BulletWorld() {
    for (auto& b : bodies) world.removeRigidBody(b.get());
  }
};

// The same scene in Bullet: every model of the pile is a box (AABB of its mesh) or a sphere.
std::unique_ptr<BulletWorld> bullet_pile(const vw::World& ours) {
  auto bw = std::make_unique<BulletWorld>();
  bw->world.setGravity({0, -9.81f, 0});
  for (vw::ModelId id : ours.models()) {
    const auto info = *ours.info(id);
    const vw::Mesh& mesh = *ours.mesh(info.mesh);
    vw::Vec3 lo = mesh.vertices[0], hi = mesh.vertices[0];
    for (const auto& v : mesh.vertices) lo = glm::min(lo, v), hi = glm::max(hi, v);
    const vw::Vec3 half = 0.5f * (hi - lo), centre = 0.5f * (hi + lo);
    std::unique_ptr<btCollisionShape> shape;
    if (ours.mesh_name(info.mesh) == "pile_ball") {
      shape = std::make_unique<btSphereShape>(half.x);
    } else {
      shape = std::make_unique<btBoxShape>(btVector3(half.x, half.y, half.z));
    }
    const vw::Vec3 p = info.pose.apply(centre);
    btTransform t(btQuaternion(info.pose.q.b, info.pose.q.c, info.pose.q.d, info.pose.q.a),
                  btVector3(p.x, p.y, p.z));
    const float mass = info.kind == vw::ModelKind::Dynamic ? info.mass : 0.0f;
    btVector3 inertia(0, 0, 0);
    if (mass > 0) shape->calculateLocalInertia(mass, inertia);
    auto state = std::make_unique<btDefaultMotionState>(t);
    btRigidBody::btRigidBodyConstructionInfo ci(mass, state.get(), shape.get(), inertia);
    ci.m_friction = info.material.friction;
    ci.m_restitution = info.material.restitution;
    // Bullet's rolling friction is a length (angular over normal impulse), scaled by the other
    // body's friction when combined; ours is a coefficient times the sphere's radius.
    ci.m_rollingFriction = info.material.rolling_resistance * half.x;
    auto body = std::make_unique<btRigidBody>(ci);
    bw->world.addRigidBody(body.get());
    bw->shapes.push_back(std::move(shape));
    bw->states.push_back(std::move(state));
    bw->bodies.push_back(std::move(body));
  }
  return bw;
}

// Arguments: bodies, the step's threads (more than 1: the server's WorkerPool as the step's
// jobs, World::set_jobs). Time is wall time, CPU the benchmark thread's alone.
void BM_StepOurs(benchmark::State& state) {
  auto w = our_pile(static_cast<int>(state.range(0)));
  if (!w) {
    state.SkipWithError("build_pile failed");
    return;
  }
  std::optional<vw::server::WorkerPool> pool;
  if (state.range(1) > 1) {
    pool.emplace(static_cast<std::size_t>(state.range(1)));
    w->set_jobs(&*pool);
  }
  for (int i = 0; i < kWarmupSteps; ++i) w->step(kDt);
  vw::StepProfile sum;
  for (auto _ : state) {
    w->step(kDt);
    const vw::StepProfile& p = w->profile();
    sum.broadphase += p.broadphase;
    sum.narrowphase += p.narrowphase;
    sum.solve += p.solve;
    sum.integrate += p.integrate;
    sum.continuous += p.continuous;
    sum.sleep += p.sleep;
    sum.commit += p.commit + p.kinematic;
  }
  int asleep = 0;
  for (auto id : w->models()) asleep += w->info(id)->sleeping;
  state.counters["asleep"] = asleep;
  // Mean milliseconds per step in each phase (StepProfile; commit includes kinematic).
  const double n = static_cast<double>(state.iterations());
  state.counters["broad_ms"] = sum.broadphase / n;
  state.counters["narrow_ms"] = sum.narrowphase / n;
  state.counters["solve_ms"] = sum.solve / n;
  state.counters["integrate_ms"] = sum.integrate / n;
  state.counters["ccd_ms"] = sum.continuous / n;
  state.counters["sleep_ms"] = sum.sleep / n;
  state.counters["commit_ms"] = sum.commit / n;
}

void BM_StepBullet(benchmark::State& state) {
  auto ours = our_pile(static_cast<int>(state.range(0)));
  if (!ours) {
    state.SkipWithError("build_pile failed");
    return;
  }
  auto bw = bullet_pile(*ours);
  for (int i = 0; i < kWarmupSteps; ++i) bw->world.stepSimulation(kDt, 0);
  for (auto _ : state) bw->world.stepSimulation(kDt, 0);
  int asleep = 0;
  for (auto& b : bw->bodies) asleep += b->getActivationState() == ISLAND_SLEEPING;
  state.counters["asleep"] = asleep;
}

}  // namespace

BENCHMARK(BM_StepOurs)
    ->ArgNames({"", "threads"})
    ->Args({100, 1})
    ->Args({1000, 1})
    ->Args({1000, 2})
    ->Args({5000, 1})
    ->Args({5000, 2})
    ->Iterations(kTimedSteps)
    ->Unit(benchmark::kMillisecond);
BENCHMARK(BM_StepBullet)
    ->Arg(100)
    ->Arg(1000)
    ->Arg(5000)
    ->Iterations(kTimedSteps)
    ->Unit(benchmark::kMillisecond);
