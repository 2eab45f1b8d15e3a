// The rigid-body step as a table of contents (Box2D's b2World_Step): the phases in order, each
// timed into StepProfile with the caller's clock. The phases are in step.hpp's files.
#include "step.hpp"

namespace vw {

void World::Impl::dynamics_forget(std::uint32_t slot) {
  // The removed model's neighbours lose their support: wake them.
  for (std::uint64_t k : contacts->touching) {
    const auto a = static_cast<std::uint32_t>(k >> 32), b = static_cast<std::uint32_t>(k);
    if (a == slot && b < slots.size() && slots[b].alive && slots[b].kind == ModelKind::Dynamic) {
      wake(b);
    }
    if (b == slot && a < slots.size() && slots[a].alive && slots[a].kind == ModelKind::Dynamic) {
      wake(a);
    }
  }
  std::erase_if(contacts->impulses, [slot](const CachedImpulse& c) {
    return static_cast<std::uint32_t>(c.key.pair >> 32) == slot ||
           static_cast<std::uint32_t>(c.key.pair) == slot;
  });
  std::erase_if(contacts->touching, [slot](std::uint64_t k) {
    return static_cast<std::uint32_t>(k >> 32) == slot || static_cast<std::uint32_t>(k) == slot;
  });
  std::erase_if(contacts->statics, [slot](const CachedStatic& s) {
    if (s.body == slot) return true;
    for (std::uint32_t k = 0; k < s.count; ++k) {
      if (s.points[k].slot == slot) return true;
    }
    return false;
  });
  std::erase_if(contacts->manifolds, [slot](const CachedManifold& m) {
    return static_cast<std::uint32_t>(m.pair >> 32) == slot ||
           static_cast<std::uint32_t>(m.pair) == slot;
  });
  std::erase(sweep_order, slot);
}

void DynamicsScratchDeleter::operator()(DynamicsScratch* s) const {
  delete s;
}

void World::Impl::dynamics_init() {
  scratch.reset(new DynamicsScratch);
}

void World::Impl::dynamics_step(float dt) {
  dyn::Step st(*this, dt);
  profile = {};
  double t = st.clock();
  const double start = t;
  auto lap = [&st, &t](double& phase) {
    const double now = st.clock();
    phase += now - t;
    t = now;
  };
  st.kinematic_velocities();
  lap(profile.kinematic);
  if (static_dirty || top_dirty) embree_commit();  // models added since the last step
  lap(profile.commit);
  st.broad_phase();
  lap(profile.broadphase);
  st.narrow_phase();
  lap(profile.narrowphase);

  const int substeps = std::max(1, def.substeps);
  const float h = dt / static_cast<float>(substeps);
  st.prepare();
  st.mark_touched();
  lap(profile.solve);
  for (int i = 0; i < substeps; ++i) {
    st.integrate_velocities(h);
    st.drive_held(h);
    lap(profile.integrate);
    st.refresh_sphere_normals(h);
    st.refresh_turning(h);
    st.warm_start();
    for (int k = 0; k < std::max(1, def.solve_iterations); ++k) st.solve(h, true);
    lap(profile.solve);
    st.integrate_positions(h);
    lap(profile.integrate);
    st.sweep();
    lap(profile.continuous);
    for (int k = 0; k < def.relax_iterations; ++k) st.solve(h, false);
    st.tally_pushes();
    lap(profile.solve);
  }
  st.refresh_turning(h);  // restitution at the step's end pose of a fast-turning body
  st.restitution();
  lap(profile.solve);
  st.write_back();
  st.store_and_events();
  st.wake_pushed();
  st.sleep();
  lap(profile.sleep);
  embree_commit();
  lap(profile.commit);
  profile.total = t - start;
}

}  // namespace vw
