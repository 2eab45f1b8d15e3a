// vwsim run and vwsim query: step a world offline and ask it what a server would ask.
#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cinttypes>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <iostream>
#include <limits>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "cli_util.hpp"
#include "vw/server/workers.hpp"
#include "vw/world/scenes.hpp"
#include "vw/world/world.hpp"
#include "vw/world/world_file.hpp"
#include "vwsim_commands.hpp"

namespace vwsim {
namespace {

using Json = nlohmann::ordered_json;
using vw::cli::num;
using vw::cli::vec;

constexpr float kDefaultRayLength = 1.0e6f;  // m: "unbounded" for any world we build
constexpr int kMaxTicks = 10'000'000;
constexpr int kMaxThreads = 256;

// Where the world comes from and how it is stepped before anything else happens.
struct WorldArgs {
  std::string world;  // a world file, or
  std::string scene;  // a built-in scene: default, pile, pusher_grid, stack
  int bodies = -1;    // pile / stack size
  unsigned seed = 1;  // pile
  int ticks = 0;
  double rate = 60;
  int threads = 1;  // WorldDef::threads
};

// The world owns no clock; the tool is the caller and hands it one for World::profile().
double steady_ms() {
  using namespace std::chrono;
  return duration<double, std::milli>(steady_clock::now().time_since_epoch()).count();
}

struct OpenWorld {
  std::unique_ptr<vw::server::WorkerPool> pool;  // --threads > 1: the step's jobs
  std::unique_ptr<vw::World> world;
  vw::scenes::SceneInfo info;
};

// More than one thread: the step's parallel phases run on a pool of that many (the caller's
// thread included), as vwserver's do.
void use_threads(OpenWorld& out, int threads) {
  if (threads <= 1) return;
  out.pool = std::make_unique<vw::server::WorkerPool>(static_cast<std::size_t>(threads));
  out.world->set_jobs(out.pool.get());
}

vw::Result<OpenWorld> open_world(const WorldArgs& a) {
  if (a.ticks < 0 || a.ticks > kMaxTicks) {
    return vw::fail("--ticks: must be in 0.." + std::to_string(kMaxTicks) + ", got " +
                    std::to_string(a.ticks));
  }
  if (!(a.rate >= 30 && a.rate <= 240)) {
    return vw::fail("--rate: must be in 30..240 Hz, got " + std::to_string(a.rate));
  }
  if (a.threads < 1 || a.threads > kMaxThreads) {
    return vw::fail("--threads: must be in 1.." + std::to_string(kMaxThreads) + ", got " +
                    std::to_string(a.threads));
  }
  if (!a.world.empty() && !a.scene.empty()) {
    return vw::fail("--world and --scene: give one of them (a file or a built-in scene)");
  }
  OpenWorld out;
  vw::WorldDef def;
  def.clock = &steady_ms;
  def.threads = a.threads;
  if (!a.world.empty()) {
    auto loaded = vw::open_world_file(a.world, def);
    if (!loaded) return vw::fail("--world: " + loaded.error().message);
    out.world = std::move(loaded->world);
    out.info = std::move(loaded->info);
    use_threads(out, a.threads);
    return out;
  }
  const std::string scene = a.scene.empty() ? "default" : a.scene;
  if (a.bodies >= 0 && scene != "pile" && scene != "stack" && scene != "large") {
    return vw::fail("--bodies: only for --scene pile, stack or large");
  }
  out.world = std::make_unique<vw::World>(def);
  use_threads(out, a.threads);
  vw::Result<vw::scenes::SceneInfo> info = vw::fail("");
  if (scene == "default") {
    info = vw::scenes::build_default_world(*out.world);
  } else if (scene == "pile") {
    info = vw::scenes::build_pile(*out.world, a.bodies < 0 ? 1000 : a.bodies, a.seed);
  } else if (scene == "large") {
    vw::scenes::LargeWorldDef large;
    if (a.bodies >= 0) large.bodies = a.bodies;
    large.seed = a.seed;
    info = vw::scenes::build_large_world(*out.world, large);
  } else if (scene == "pusher_grid") {
    info = vw::scenes::build_pusher_grid(*out.world);
  } else if (scene == "stack") {
    info = vw::scenes::build_stack(*out.world, a.bodies < 0 ? 10 : a.bodies);
  } else {
    return vw::fail("--scene: unknown scene '" + scene +
                    "' (default, large, pile, pusher_grid, stack)");
  }
  if (!info) return vw::fail("--scene " + scene + ": " + info.error().message);
  out.info = std::move(*info);
  return out;
}

void add_world_options(CLI::App* cmd, WorldArgs& a) {
  cmd->add_option("--world", a.world, "World file (JSON, docs/WORLD_FORMAT.md)");
  cmd->add_option("--scene", a.scene, "Built-in scene: default, large, pile, pusher_grid, stack");
  cmd->add_option("--bodies", a.bodies,
                  "Bodies of the pile (1000), the large world (5000) or boxes of the stack (10)");
  cmd->add_option("--seed", a.seed, "Seed of the pile or the large world");
  cmd->add_option("--rate", a.rate, "Tick rate in Hz, 30..240 (60)");
  cmd->add_option("--threads", a.threads,
                  "Threads of the step (a worker pool as its jobs, World::set_jobs) and of "
                  "Embree's builder (WorldDef::threads), 1.." +
                      std::to_string(kMaxThreads) + " (1)");
}

bool movable(vw::ModelKind k) {
  return k != vw::ModelKind::Stationary;
}

// A NaN or infinity would print as null: refuse rather than print it.
bool all_finite(const Json& j) {
  if (j.is_number_float()) return std::isfinite(j.get<double>());
  if (j.is_array() || j.is_object()) {
    return std::all_of(j.begin(), j.end(), [](const Json& x) { return all_finite(x); });
  }
  return true;
}

int print(const Json& j) {
  if (!all_finite(j)) return vw::cli::error_exit("vwsim", "a result is not finite: " + j.dump());
  std::cout << j.dump() << "\n";
  return 0;
}

// ---------------------------------------------------------------------------------------------
// vwsim run

struct RunArgs {
  WorldArgs world;
  bool json = false;
  std::string trace;  // JSON lines file, one record per tick
};

// One tick's record as a JSON line, written by hand so that every float prints with %.9g and
// reads back bit for bit (nlohmann would print the float's double expansion).
class TickRecord {
 public:
  void key(const char* k) {
    comma();
    text_ += '"';
    text_ += k;
    text_ += "\":";
    first_ = true;  // the value follows the colon without a comma
  }
  void open(char c) {
    comma();
    text_ += c;
    first_ = true;
  }
  void close(char c) {
    text_ += c;
    first_ = false;
  }
  void number(double x, const char* format) {
    if (!std::isfinite(x)) finite_ = false;
    char buf[40];
    std::snprintf(buf, sizeof buf, format, x);
    literal(buf);
  }
  void number(float x) { number(static_cast<double>(x), "%.9g"); }
  void number(std::uint64_t x) { literal(std::to_string(x)); }
  void string(std::string_view s) { literal(Json(std::string(s)).dump()); }
  void boolean(bool b) { literal(b ? "true" : "false"); }
  void literal(std::string_view s) {
    comma();
    text_ += s;
  }
  void vec(const vw::Vec3& v) {
    open('[');
    for (int i = 0; i < 3; ++i) number(v[i]);
    close(']');
  }
  void quat(const vw::Quat& q) {
    open('[');
    for (float x : {q.a, q.b, q.c, q.d}) number(x);
    close(']');
  }
  bool finite() const { return finite_; }
  const std::string& text() const { return text_; }

 private:
  void comma() {
    if (!first_) text_ += ',';
    first_ = false;
  }
  std::string text_;
  bool first_ = true;
  bool finite_ = true;
};

// {tick, hash, step_ms: {phase: ms}, bodies: [{id, name, kind, q, p, v, w, asleep}]}.
TickRecord tick_record(const vw::World& world, const std::vector<vw::ModelId>& bodies) {
  TickRecord r;
  r.open('{');
  r.key("tick");
  r.number(world.tick());
  char hash[24];
  std::snprintf(hash, sizeof hash, "0x%016" PRIx64, world.state_hash());
  r.key("hash");
  r.string(hash);
  const vw::StepProfile& prof = world.profile();
  // StepProfile's phases, in step order (world.hpp says what each covers).
  const std::pair<const char*, double> phases[] = {
      {"kinematic", prof.kinematic},     {"commit", prof.commit}, {"broadphase", prof.broadphase},
      {"narrowphase", prof.narrowphase}, {"solve", prof.solve},   {"integrate", prof.integrate},
      {"continuous", prof.continuous},   {"sleep", prof.sleep},   {"total", prof.total}};
  r.key("step_ms");
  r.open('{');
  for (const auto& [name, ms] : phases) {
    r.key(name);
    r.number(ms, "%.6g");
  }
  r.close('}');
  r.key("bodies");
  r.open('[');
  for (vw::ModelId id : bodies) {
    const auto info = world.info(id);
    r.open('{');
    r.key("id");
    r.number(id.pack());
    r.key("name");
    r.string(info->name);
    r.key("kind");
    r.string(vw::to_string(info->kind));
    r.key("q");
    r.quat(info->pose.q);
    r.key("p");
    r.vec(info->pose.p);
    r.key("v");
    r.vec(info->linear_velocity);
    r.key("w");
    r.vec(info->angular_velocity);
    r.key("asleep");
    r.boolean(info->sleeping);
    r.close('}');
  }
  r.close(']');
  r.close('}');
  return r;
}

struct FileCloser {
  void operator()(std::FILE* f) const { std::fclose(f); }
};

int run_run(const RunArgs& a) {
  auto opened = open_world(a.world);
  if (!opened) return vw::cli::error_exit("vwsim", "run: " + opened.error().message);
  vw::World& world = *opened->world;
  const float dt = static_cast<float>(1.0 / a.world.rate);

  std::unique_ptr<std::FILE, FileCloser> trace;
  if (!a.trace.empty()) {
    trace.reset(std::fopen(a.trace.c_str(), "w"));
    if (!trace) {
      return vw::cli::error_exit("vwsim", "run: --trace: cannot open '" + a.trace +
                                              "' for writing: " + std::strerror(errno));
    }
  }

  std::vector<vw::ModelId> bodies;
  int counts[3] = {0, 0, 0};
  for (vw::ModelId id : world.models()) {
    const auto info = world.info(id);
    ++counts[static_cast<int>(info->kind)];
    if (movable(info->kind)) bodies.push_back(id);
  }

  double total_ms = 0, max_ms = 0;
  std::vector<double> step_ms;
  step_ms.reserve(static_cast<std::size_t>(std::max(a.world.ticks, 0)));
  for (int t = 0; t < a.world.ticks; ++t) {
    world.step(dt);
    total_ms += world.profile().total;
    step_ms.push_back(world.profile().total);
    max_ms = std::max(max_ms, world.profile().total);
    if (!a.json && !trace) continue;
    const TickRecord record = tick_record(world, bodies);
    if (!record.finite()) {
      return vw::cli::error_exit("vwsim", "run: tick " + std::to_string(world.tick()) +
                                              ": a result is not finite: " + record.text());
    }
    if (a.json) std::cout << record.text() << "\n";
    if (trace && std::fprintf(trace.get(), "%s\n", record.text().c_str()) < 0) {
      return vw::cli::error_exit(
          "vwsim", "run: --trace: cannot write '" + a.trace + "': " + std::strerror(errno));
    }
  }
  if (trace && std::fclose(trace.release()) != 0) {
    return vw::cli::error_exit(
        "vwsim", "run: --trace: cannot write '" + a.trace + "': " + std::strerror(errno));
  }
  if (a.json) return 0;

  const int dynamic = counts[static_cast<int>(vw::ModelKind::Dynamic)];
  int asleep = 0;
  for (vw::ModelId id : bodies) {
    const auto info = world.info(id);
    if (info->kind == vw::ModelKind::Dynamic && info->sleeping) ++asleep;
  }
  const double mean_ms = a.world.ticks > 0 ? total_ms / a.world.ticks : 0.0;
  std::printf("world: %s, %zu models (%d dynamic, %d kinematic, %d stationary)\n",
              opened->info.name.c_str(), world.model_count(), dynamic,
              counts[static_cast<int>(vw::ModelKind::Kinematic)],
              counts[static_cast<int>(vw::ModelKind::Stationary)]);
  std::printf("ticks: %d at %g Hz (%.3f s simulated)\n", a.world.ticks, a.world.rate,
              a.world.ticks / a.world.rate);
  auto percentile = [&](double p) {  // nearest rank
    if (step_ms.empty()) return 0.0;
    std::vector<double> v = step_ms;
    const auto k = static_cast<std::size_t>(std::ceil(p / 100 * static_cast<double>(v.size())));
    const std::size_t i = std::min(v.size() - 1, k == 0 ? 0 : k - 1);
    std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(i), v.end());
    return v[i];
  };
  std::printf("step: mean %.3f ms, p50 %.3f ms, p99 %.3f ms, max %.3f ms\n", mean_ms,
              percentile(50), percentile(99), max_ms);
  std::printf("asleep: %d of %d dynamic bodies\n", asleep, dynamic);
  std::printf("state hash: 0x%016" PRIx64 "\n", world.state_hash());
  return 0;
}

// ---------------------------------------------------------------------------------------------
// vwsim query

struct QueryArgs {
  WorldArgs world;
  std::string from, to, dir, eye, targets, point, ignore, model, a, b;
  float max = kDefaultRayLength;
  float radius = 0;
};

vw::Result<vw::Vec3> point_arg(const std::string& flag, const std::string& value) {
  if (value.empty()) return vw::fail(flag + ": required (X,Y,Z)");
  auto v = vw::cli::parse_list(flag, value, 3);
  if (!v) return std::unexpected(v.error());
  return vw::Vec3((*v)[0], (*v)[1], (*v)[2]);
}

vw::Result<vw::ModelId> model_arg(const vw::World& world, const std::string& flag,
                                  const std::string& name) {
  if (name.empty()) return vw::fail(flag + ": required (a model name)");
  auto id = world.find(name);
  if (!id) return vw::fail(flag + ": no model named '" + name + "'");
  return *id;
}

vw::Result<std::vector<vw::ModelId>> ignore_arg(const vw::World& world, const std::string& list) {
  std::vector<vw::ModelId> out;
  if (list.empty()) return out;
  std::size_t start = 0;
  while (start <= list.size()) {
    const std::size_t end = std::min(list.find(',', start), list.size());
    auto id = model_arg(world, "--ignore", list.substr(start, end - start));
    if (!id) return std::unexpected(id.error());
    out.push_back(*id);
    start = end + 1;
  }
  return out;
}

std::string name_of(const vw::World& world, vw::ModelId id) {
  const auto info = world.info(id);
  return info ? std::string(info->name) : std::string();
}

using QueryFn = vw::Result<Json> (*)(vw::World&, const QueryArgs&, const vw::QueryFilter&);

vw::Result<Json> query_ray(vw::World& world, const QueryArgs& a, const vw::QueryFilter& f) {
  auto from = point_arg("--from", a.from);
  if (!from) return std::unexpected(from.error());
  auto dir = point_arg("--dir", a.dir);
  if (!dir) return std::unexpected(dir.error());
  const float length = glm::length(*dir);
  if (!(length > 1e-12f) || !std::isfinite(length)) return vw::fail("--dir: must not be zero");
  if (!(a.max > 0) || !std::isfinite(a.max)) return vw::fail("--max: must be a distance > 0");
  const auto hit = world.raycast(*from, *dir / length, a.max, f);
  if (!hit) return Json{{"hit", false}};
  return Json{{"hit", true},
              {"model", name_of(world, hit->model)},
              {"id", hit->model.pack()},
              {"triangle", hit->triangle},
              {"point", vec(hit->point)},
              {"normal", vec(hit->normal)},
              {"distance", num(hit->distance)}};
}

vw::Result<Json> query_los(vw::World& world, const QueryArgs& a, const vw::QueryFilter& f) {
  auto from = point_arg("--from", a.from);
  if (!from) return std::unexpected(from.error());
  auto to = point_arg("--to", a.to);
  if (!to) return std::unexpected(to.error());
  return Json{{"visible", world.line_of_sight(*from, *to, f)}};
}

vw::Result<Json> query_visibility(vw::World& world, const QueryArgs& a, const vw::QueryFilter& f) {
  auto eye = point_arg("--eye", a.eye);
  if (!eye) return std::unexpected(eye.error());
  if (a.targets.empty()) return vw::fail("--targets: required (X,Y,Z;X,Y,Z;...)");
  std::vector<vw::Vec3> targets;
  std::size_t start = 0;
  while (start <= a.targets.size()) {
    const std::size_t end = std::min(a.targets.find(';', start), a.targets.size());
    auto t = point_arg("--targets", a.targets.substr(start, end - start));
    if (!t) return std::unexpected(t.error());
    targets.push_back(*t);
    start = end + 1;
  }
  std::vector<std::uint8_t> out(targets.size(), 0);
  world.visibility(*eye, targets, out, f);
  Json visible = Json::array();
  for (std::uint8_t v : out) visible.push_back(v != 0);
  return Json{{"visible", visible}};
}

vw::Result<Json> query_closest(vw::World& world, const QueryArgs& a, const vw::QueryFilter& f) {
  auto p = point_arg("--point", a.point);
  if (!p) return std::unexpected(p.error());
  if (!(a.radius > 0) || !std::isfinite(a.radius)) {
    return vw::fail("--radius: required, a distance > 0");
  }
  const auto c = world.closest_point(*p, a.radius, f);
  if (!c) return Json{{"found", false}};
  return Json{{"found", true},          {"model", name_of(world, c->model)},
              {"id", c->model.pack()},  {"triangle", c->triangle},
              {"point", vec(c->point)}, {"distance", num(c->distance)}};
}

vw::Result<Json> query_inside(vw::World& world, const QueryArgs& a, const vw::QueryFilter&) {
  auto id = model_arg(world, "--model", a.model);
  if (!id) return std::unexpected(id.error());
  auto p = point_arg("--point", a.point);
  if (!p) return std::unexpected(p.error());
  auto inside = world.inside(*id, *p);
  if (!inside) return vw::fail("--model " + a.model + ": " + inside.error().message);
  return Json{{"inside", *inside}};
}

vw::Result<Json> query_overlap(vw::World& world, const QueryArgs& a, const vw::QueryFilter&) {
  auto ia = model_arg(world, "--a", a.a);
  if (!ia) return std::unexpected(ia.error());
  auto ib = model_arg(world, "--b", a.b);
  if (!ib) return std::unexpected(ib.error());
  auto overlap = world.overlap(*ia, *ib);
  if (!overlap) return vw::fail("overlap: " + overlap.error().message);
  return Json{{"overlap", *overlap}};
}

int run_query(const std::string& kind, QueryFn fn, const QueryArgs& a) {
  auto opened = open_world(a.world);
  if (!opened) return vw::cli::error_exit("vwsim", "query " + kind + ": " + opened.error().message);
  vw::World& world = *opened->world;
  auto ignore = ignore_arg(world, a.ignore);
  if (!ignore) return vw::cli::error_exit("vwsim", "query " + kind + ": " + ignore.error().message);
  const float dt = static_cast<float>(1.0 / a.world.rate);
  for (int t = 0; t < a.world.ticks; ++t) world.step(dt);
  world.commit();
  const vw::QueryFilter filter{*ignore};
  auto result = fn(world, a, filter);
  if (!result) return vw::cli::error_exit("vwsim", "query " + kind + ": " + result.error().message);
  return print(*result);
}

}  // namespace

void add_world_commands(CLI::App& app, int& status) {
  auto run = std::make_shared<RunArgs>();
  CLI::App* run_cmd =
      app.add_subcommand("run", "Step a world file or a built-in scene and print the poses");
  add_world_options(run_cmd, run->world);
  run_cmd->add_option("--ticks", run->world.ticks, "Ticks to step")->required();
  run_cmd->add_flag("--json", run->json,
                    "One JSON line per tick instead of the summary: {tick, hash, step_ms, bodies: "
                    "[{id, name, kind, q, p, v, w, asleep}]} for movables, floats as %.9g");
  CLI::Option* trace = run_cmd->add_option(
      "--trace", run->trace,
      "Also write the --json records to FILE, one line per tick, as they are made");
  run_cmd->callback([run, trace, &status] {
    status = trace->count() > 0 && run->trace.empty()
                 ? vw::cli::error_exit("vwsim", "run: --trace: needs a file name")
                 : run_run(*run);
  });

  auto q = std::make_shared<QueryArgs>();
  CLI::App* query = app.add_subcommand(
      "query", "Ask a world one question (ray, los, visibility, closest, inside, overlap)");
  query->require_subcommand(1);
  add_world_options(query, q->world);
  query->add_option("--ticks", q->world.ticks, "Ticks to step before asking (0)");

  auto add = [&](const char* name, const char* help, QueryFn fn) {
    CLI::App* sub = query->add_subcommand(name, help);
    sub->fallthrough();  // --world, --ticks, ... may follow the query kind
    const std::string kind = name;
    sub->callback([q, fn, kind, &status] { status = run_query(kind, fn, *q); });
    return sub;
  };
  CLI::App* ray =
      add("ray", "First hit along a ray: model, triangle, point, normal, distance", query_ray);
  ray->add_option("--from", q->from, "Origin X,Y,Z");
  ray->add_option("--dir", q->dir, "Direction X,Y,Z (normalised here)");
  ray->add_option("--max", q->max, "Longest distance, m");
  ray->add_option("--ignore", q->ignore, "Models to look through: NAME,NAME,...");
  CLI::App* los = add("los", "Is the segment from --from to --to unobstructed?", query_los);
  los->add_option("--from", q->from, "X,Y,Z");
  los->add_option("--to", q->to, "X,Y,Z");
  los->add_option("--ignore", q->ignore, "Models to look through: NAME,NAME,...");
  CLI::App* vis = add("visibility", "Which targets the eye sees (batched)", query_visibility);
  vis->add_option("--eye", q->eye, "X,Y,Z");
  vis->add_option("--targets", q->targets, "X,Y,Z;X,Y,Z;...");
  vis->add_option("--ignore", q->ignore, "Models to look through: NAME,NAME,...");
  CLI::App* closest = add("closest", "Nearest surface point within --radius", query_closest);
  closest->add_option("--point", q->point, "X,Y,Z");
  closest->add_option("--radius", q->radius, "Search radius, m");
  closest->add_option("--ignore", q->ignore, "Models to skip: NAME,NAME,...");
  CLI::App* inside = add("inside", "Is the point inside the (coherent) model?", query_inside);
  inside->add_option("--model", q->model, "Model name");
  inside->add_option("--point", q->point, "X,Y,Z");
  CLI::App* overlap = add("overlap", "Do two models' surfaces intersect?", query_overlap);
  overlap->add_option("--a", q->a, "Model name");
  overlap->add_option("--b", q->b, "Model name");
}

}  // namespace vwsim
