// Persistence of the world's dynamic state (server/persistence.hpp): the Checkpointer and reader
// on their own, World::set_body_state, and the vwserver binary killed with SIGKILL and
// restarted on its database. Every wait is bounded.
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <spawn.h>
#include <sqlite3.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <optional>
#include <random>
#include <regex>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>
#include <spdlog/spdlog.h>

#include "cli_runner.hpp"
#include "server_process.hpp"
#include "vw/client/connection.hpp"
#include "vw/geometry/primitives.hpp"
#include "vw/geometry/quaternion.hpp"
#include "vw/server/authority.hpp"
#include "vw/server/config.hpp"
#include "vw/server/persistence.hpp"
#include "vw/server/server.hpp"
#include "vw/world/scenes.hpp"
#include "vw/world/world.hpp"

namespace {

using namespace vw;
using namespace vw::server;
using namespace std::chrono_literals;
using Ms = std::chrono::milliseconds;

// A directory of its own under the system's temporary directory, removed at the end.
struct TempDir {
  std::filesystem::path path;
  TempDir() {
    std::string tmpl = (std::filesystem::temp_directory_path() / "vw-persist-XXXXXX").string();
    path = mkdtemp(tmpl.data()) ? tmpl : std::string();
  }
  ~TempDir() {
    std::error_code ec;
    std::filesystem::remove_all(path, ec);
  }
  std::string file(const std::string& name) const { return (path / name).string(); }
};

bool same_bits(float a, float b) {
  return std::memcmp(&a, &b, sizeof a) == 0;
}
bool same_bits(const Vec3& a, const Vec3& b) {
  return same_bits(a.x, b.x) && same_bits(a.y, b.y) && same_bits(a.z, b.z);
}
bool same_bits(const Pose& a, const Pose& b) {
  return same_bits(a.q.a, b.q.a) && same_bits(a.q.b, b.q.b) && same_bits(a.q.c, b.q.c) &&
         same_bits(a.q.d, b.q.d) && same_bits(a.p, b.p);
}

void expect_same(const WorldState& a, const WorldState& b) {
  ASSERT_EQ(a.bodies.size(), b.bodies.size());
  std::map<std::string, const BodyRecord*> by_name;
  for (const BodyRecord& r : b.bodies) by_name[r.name] = &r;
  for (const BodyRecord& r : a.bodies) {
    ASSERT_TRUE(by_name.contains(r.name)) << r.name;
    const BodyRecord& o = *by_name[r.name];
    EXPECT_TRUE(same_bits(r.pose, o.pose)) << r.name;
    EXPECT_TRUE(same_bits(r.linear_velocity, o.linear_velocity)) << r.name;
    EXPECT_TRUE(same_bits(r.angular_velocity, o.angular_velocity)) << r.name;
    EXPECT_EQ(r.sleeping, o.sleeping) << r.name;
    EXPECT_EQ(r.kind, o.kind) << r.name;
  }
}

// The default world after a few impulses and steps: some bodies awake and moving, some asleep.
std::unique_ptr<World> stirred_default_world() {
  auto world = std::make_unique<World>();
  EXPECT_TRUE(scenes::build_default_world(*world));
  for (int i = 0; i < 90; ++i) world->step(1.0f / 60);  // let the world settle a little
  int pushed = 0;
  for (ModelId id : world->models()) {
    const auto info = world->info(id);
    if (info->kind != ModelKind::Dynamic || ++pushed % 4 != 0) continue;
    EXPECT_TRUE(world->apply_impulse(id, Vec3(0.3f, 2.0f, -0.1f) * info->mass, info->pose.p));
  }
  for (int i = 0; i < 10; ++i) world->step(1.0f / 60);
  return world;
}

std::string sqlite_text(const std::string& path, const char* sql) {
  sqlite3* db = nullptr;
  std::string out;
  if (sqlite3_open_v2(path.c_str(), &db, SQLITE_OPEN_READWRITE, nullptr) == SQLITE_OK) {
    sqlite3_stmt* st = nullptr;
    if (sqlite3_prepare_v2(db, sql, -1, &st, nullptr) == SQLITE_OK &&
        sqlite3_step(st) == SQLITE_ROW) {
      const unsigned char* t = sqlite3_column_text(st, 0);
      out = t ? reinterpret_cast<const char*>(t) : "";
    } else {
      out = std::string("error: ") + sqlite3_errmsg(db);
    }
    sqlite3_finalize(st);
  }
  sqlite3_close(db);
  return out;
}

bool sqlite_exec(const std::string& path, const std::string& sql) {
  sqlite3* db = nullptr;
  bool ok = sqlite3_open(path.c_str(), &db) == SQLITE_OK &&
            sqlite3_exec(db, sql.c_str(), nullptr, nullptr, nullptr) == SQLITE_OK;
  sqlite3_close(db);
  return ok;
}

// ---- units ----

TEST(Persistence, CheckpointRestoresBitExactIntoAFreshWorld) {
  TempDir dir;
  const std::string db = dir.file("world.db");
  auto world = stirred_default_world();
  WorldState saved;
  capture_state(*world, saved);
  ASSERT_EQ(saved.bodies.size(), 58u);  // every movable model of the default world
  std::size_t awake = 0, asleep = 0;
  for (const BodyRecord& r : saved.bodies) (r.sleeping ? asleep : awake)++;
  EXPECT_GT(awake, 0u);
  WorldState copy = saved;
  {
    auto cp = Checkpointer::open(db, "default", false);
    ASSERT_TRUE(cp) << cp.error().message;
    ASSERT_TRUE((*cp)->flush(copy));
    EXPECT_EQ((*cp)->stats().checkpoints, 1u);
    EXPECT_EQ((*cp)->stats().failures, 0u);
    EXPECT_GT((*cp)->stats().last_ms, 0.0);
  }
  auto read = read_state(db);
  ASSERT_TRUE(read) << read.error().message;
  ASSERT_TRUE(*read);
  EXPECT_EQ((*read)->state.tick, world->tick());
  EXPECT_EQ((*read)->world, "default");
  EXPECT_EQ((*read)->schema_version, kPersistenceSchemaVersion);
  EXPECT_TRUE((*read)->bad_rows.empty());
  expect_same(saved, (*read)->state);

  // A fresh world restored from the rows holds the same state, bit for bit, sleep included.
  World fresh;
  ASSERT_TRUE(scenes::build_default_world(fresh));
  const RestoreReport rep = apply_state(fresh, (*read)->state);
  EXPECT_EQ(rep.restored, 58u);
  EXPECT_TRUE(rep.not_restored.empty());
  EXPECT_EQ(rep.from_world_file, 0u);
  WorldState again;
  capture_state(fresh, again);
  expect_same(saved, again);
}

TEST(Persistence, WalModeIsOn) {
  TempDir dir;
  const std::string db = dir.file("wal.db");
  auto cp = Checkpointer::open(db, "default", false);
  ASSERT_TRUE(cp) << cp.error().message;
  EXPECT_EQ(sqlite_text(db, "PRAGMA journal_mode"), "wal");
}

TEST(Persistence, NewestStateWinsAndWritesAreCounted) {
  TempDir dir;
  const std::string db = dir.file("w.db");
  auto world = stirred_default_world();
  auto cp = Checkpointer::open(db, "default", false);
  ASSERT_TRUE(cp) << cp.error().message;
  WorldState s;
  for (int i = 0; i < 200; ++i) {
    capture_state(*world, s);
    s.tick = static_cast<std::uint64_t>(i);
    (*cp)->submit(s);  // never waits; a waiting state is replaced
  }
  capture_state(*world, s);
  s.tick = 1000;
  ASSERT_TRUE((*cp)->flush(s));
  EXPECT_LE((*cp)->stats().checkpoints, 201u);
  EXPECT_GE((*cp)->stats().checkpoints, 1u);
  auto read = read_state(db);
  ASSERT_TRUE(read && *read);
  EXPECT_EQ((*read)->state.tick, 1000u);
}

// World: a floor, dynamic "crate" and "ball", kinematic "door"; `second` differs: the ball is
// gone, the door is stationary now, a "newcomer" is new.
void small_world(World& w, bool second) {
  const MeshId floor = *w.add_mesh("floor", *primitives::box({5, 0.25f, 5}));
  const MeshId box = *w.add_mesh("box", *primitives::box({0.2f, 0.2f, 0.2f}));
  const MeshId ball = *w.add_mesh("ball", *primitives::ico_sphere(0.2f, 2));
  ASSERT_TRUE(w.add_model({"floor",
                           floor,
                           ModelKind::Stationary,
                           Pose::translation({0, -0.25f, 0}),
                           {},
                           Vec3(0),
                           Vec3(0)}));
  ASSERT_TRUE(w.add_model(
      {"crate", box, ModelKind::Dynamic, Pose::translation({0, 0.2f, 0}), {}, Vec3(0), Vec3(0)}));
  if (!second) {
    ASSERT_TRUE(w.add_model(
        {"ball", ball, ModelKind::Dynamic, Pose::translation({1, 0.2f, 0}), {}, Vec3(0), Vec3(0)}));
  } else {
    ASSERT_TRUE(w.add_model({"newcomer",
                             ball,
                             ModelKind::Dynamic,
                             Pose::translation({-1, 0.2f, 0}),
                             {},
                             Vec3(0),
                             Vec3(0)}));
  }
  ASSERT_TRUE(w.add_model({"door",
                           box,
                           second ? ModelKind::Stationary : ModelKind::Kinematic,
                           Pose::translation({2, 1, 0}),
                           {},
                           Vec3(0),
                           Vec3(0)}));
}

TEST(Persistence, ReconcilesByName) {
  World a;
  small_world(a, false);
  ASSERT_TRUE(a.set_pose(*a.find("crate"), Pose::translation({0.5f, 0.2f, 0.5f})));
  WorldState s;
  capture_state(a, s);
  ASSERT_EQ(s.bodies.size(), 3u);  // crate, ball, door: not the floor

  World b;
  small_world(b, true);
  const RestoreReport rep = apply_state(b, s);
  EXPECT_EQ(rep.restored, 1u);
  ASSERT_EQ(rep.not_restored.size(), 2u);
  std::string all = rep.not_restored[0] + "\n" + rep.not_restored[1];
  EXPECT_NE(all.find("ball: no model"), std::string::npos) << all;
  EXPECT_NE(all.find("door: the model is stationary"), std::string::npos) << all;
  EXPECT_EQ(rep.from_world_file, 1u);  // the newcomer
  EXPECT_FLOAT_EQ(b.info(*b.find("crate"))->pose.p.x, 0.5f);
  EXPECT_FLOAT_EQ(b.info(*b.find("newcomer"))->pose.p.x, -1.0f);
}

TEST(Persistence, AvatarsAreNeverCaptured) {
  EXPECT_TRUE(is_avatar_name("avatar_1/head"));
  EXPECT_TRUE(is_avatar_name("avatar_12/left_hand"));
  EXPECT_TRUE(is_avatar_name("avatar_3/right_hand"));
  EXPECT_FALSE(is_avatar_name("avatar_/head"));
  EXPECT_FALSE(is_avatar_name("avatar_x/head"));
  EXPECT_FALSE(is_avatar_name("avatar_1/foot"));
  EXPECT_FALSE(is_avatar_name("box_01"));
  World w;
  small_world(w, false);
  auto meshes = add_avatar_meshes(w);
  ASSERT_TRUE(meshes);
  ASSERT_TRUE(add_avatar(w, *meshes, "avatar_1", spawn_poses(Pose::translation({0, 1.7f, 2})),
                         0xffffffffu));
  WorldState s;
  capture_state(w, s);
  EXPECT_EQ(s.bodies.size(), 3u);
  for (const BodyRecord& r : s.bodies) EXPECT_FALSE(is_avatar_name(r.name)) << r.name;
}

TEST(Persistence, SetBodyStateSleepsAndWakes) {
  World w;
  small_world(w, false);
  const ModelId crate = *w.find("crate");
  const Pose at{Quat::identity(), Vec3(0, 0.2f, 0)};
  // Asleep: the velocities are dropped and the body stays exactly where it was put.
  ASSERT_TRUE(w.set_body_state(crate, at, Vec3(1, 0, 0), Vec3(0, 1, 0), true));
  auto i = w.info(crate);
  EXPECT_TRUE(i->sleeping);
  EXPECT_EQ(i->linear_velocity, Vec3(0));
  for (int k = 0; k < 30; ++k) w.step(1.0f / 60);
  i = w.info(crate);
  EXPECT_TRUE(i->sleeping);
  EXPECT_TRUE(same_bits(i->pose, at));
  // Awake with a velocity: it moves.
  ASSERT_TRUE(w.set_body_state(crate, at, Vec3(1, 0, 0), Vec3(0), false));
  i = w.info(crate);
  EXPECT_FALSE(i->sleeping);
  EXPECT_EQ(i->linear_velocity, Vec3(1, 0, 0));
  w.step(1.0f / 60);
  EXPECT_GT(w.info(crate)->pose.p.x, 0.005f);
  // Bad input is refused and changes nothing.
  const Pose before = w.info(crate)->pose;
  const float nan = std::nanf("");
  EXPECT_FALSE(w.set_body_state(crate, Pose{Quat{1, 1, 0, 0}, Vec3(0)}, Vec3(0), Vec3(0), false));
  EXPECT_FALSE(
      w.set_body_state(crate, Pose{Quat::identity(), Vec3(nan, 0, 0)}, Vec3(0), Vec3(0), false));
  EXPECT_FALSE(w.set_body_state(crate, at, Vec3(0, nan, 0), Vec3(0), false));
  EXPECT_TRUE(same_bits(w.info(crate)->pose, before));
  auto stationary = w.set_body_state(*w.find("floor"), at, Vec3(0), Vec3(0), false);
  ASSERT_FALSE(stationary);
  EXPECT_NE(stationary.error().message.find("stationary"), std::string::npos);
  auto door = w.set_body_state(*w.find("door"), at, Vec3(0), Vec3(0), true);
  ASSERT_FALSE(door);
  EXPECT_NE(door.error().message.find("kinematic"), std::string::npos);
  EXPECT_TRUE(w.set_body_state(*w.find("door"), at, Vec3(0), Vec3(0), false));
}

TEST(Persistence, BadFilesAreClearErrors) {
  TempDir dir;
  // Not a database: both the reader and the writer refuse it, naming it and --fresh.
  const std::string junk = dir.file("junk.db");
  std::ofstream(junk) << std::string(8192, 'x');
  auto r = read_state(junk);
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find(junk), std::string::npos) << r.error().message;
  EXPECT_NE(r.error().message.find("not a database"), std::string::npos) << r.error().message;
  EXPECT_NE(r.error().message.find("--fresh"), std::string::npos) << r.error().message;
  auto w = Checkpointer::open(junk, "default", false);
  ASSERT_FALSE(w);
  EXPECT_NE(w.error().message.find(junk), std::string::npos) << w.error().message;
  // --fresh replaces it.
  auto f = Checkpointer::open(junk, "default", true);
  ASSERT_TRUE(f) << f.error().message;
  f->reset();
  EXPECT_TRUE(read_state(junk));

  // A database of another schema version.
  const std::string other = dir.file("other.db");
  {
    auto cp = Checkpointer::open(other, "default", false);
    ASSERT_TRUE(cp);
  }
  ASSERT_TRUE(sqlite_exec(other, "UPDATE meta SET value = 99 WHERE key = 'schema_version'"));
  r = read_state(other);
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("schema version 99"), std::string::npos) << r.error().message;
  EXPECT_NE(r.error().message.find("--fresh"), std::string::npos);
  // Someone else's database.
  const std::string foreign = dir.file("foreign.db");
  ASSERT_TRUE(sqlite_exec(foreign, "CREATE TABLE t (x); INSERT INTO t VALUES (1);"));
  r = read_state(foreign);
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("not a vwserver database"), std::string::npos);

  // A path that cannot be written.
  const std::string nowhere = dir.file("no/such/dir/world.db");
  w = Checkpointer::open(nowhere, "default", false);
  ASSERT_FALSE(w);
  EXPECT_NE(w.error().message.find(nowhere), std::string::npos) << w.error().message;
  // Nothing there yet: nothing to restore, not an error.
  r = read_state(dir.file("absent.db"));
  ASSERT_TRUE(r);
  EXPECT_FALSE(*r);
}

TEST(Persistence, BadRowsAreSkipped) {
  TempDir dir;
  const std::string db = dir.file("rows.db");
  World world;
  small_world(world, false);
  WorldState s;
  capture_state(world, s);
  {
    auto cp = Checkpointer::open(db, "default", false);
    ASSERT_TRUE(cp);
    ASSERT_TRUE((*cp)->flush(s));
  }
  // A NaN (SQLite stores it as NULL, which NOT NULL refuses: write a NULL-free non-number
  // instead), a non-unit rotation, an unknown kind.
  ASSERT_TRUE(sqlite_exec(db, "UPDATE bodies SET px = 'not a number' WHERE name = 'ball'"));
  ASSERT_TRUE(sqlite_exec(db, "UPDATE bodies SET qw = 2.0 WHERE name = 'crate'"));
  ASSERT_TRUE(sqlite_exec(db, "UPDATE bodies SET kind = 'wobbly' WHERE name = 'door'"));
  auto r = read_state(db);
  ASSERT_TRUE(r) << r.error().message;
  ASSERT_TRUE(*r);
  EXPECT_EQ((*r)->state.bodies.size(), 0u);
  ASSERT_EQ((*r)->bad_rows.size(), 3u);
  std::string all;
  for (const auto& b : (*r)->bad_rows) all += b + "\n";
  EXPECT_NE(all.find("'ball': a value is not a number"), std::string::npos) << all;
  EXPECT_NE(all.find("'crate': the rotation is not a unit quaternion"), std::string::npos) << all;
  EXPECT_NE(all.find("'door': unknown kind"), std::string::npos) << all;
}

TEST(Persistence, NanIsNeverWrittenAsAValue) {
  // A NaN in the state becomes NULL in SQLite; the writer's NOT NULL refuses the checkpoint, so
  // the previous one stays (and the failure is counted).
  TempDir dir;
  const std::string db = dir.file("nan.db");
  World world;
  small_world(world, false);
  WorldState s;
  capture_state(world, s);
  s.tick = 7;
  auto cp = Checkpointer::open(db, "default", false);
  ASSERT_TRUE(cp);
  ASSERT_TRUE((*cp)->flush(s));
  capture_state(world, s);
  s.tick = 8;
  s.bodies[0].linear_velocity.x = std::nanf("");
  auto bad = (*cp)->flush(s);
  ASSERT_FALSE(bad);
  EXPECT_NE(bad.error().message.find(db), std::string::npos) << bad.error().message;
  EXPECT_EQ((*cp)->stats().failures, 1u);
  auto r = read_state(db);
  ASSERT_TRUE(r && *r);
  EXPECT_EQ((*r)->state.tick, 7u);
}

TEST(Persistence, CommandLineFlags) {
  const char* ok[] = {"vwserver", "--db", "/tmp/x.db", "--checkpoint-interval", "0.25", "--fresh"};
  auto parsed = parse_command_line(6, ok);
  ASSERT_TRUE(std::holds_alternative<ServerConfig>(parsed));
  const auto& c = std::get<ServerConfig>(parsed);
  EXPECT_EQ(c.db_path, "/tmp/x.db");
  EXPECT_DOUBLE_EQ(c.checkpoint_interval, 0.25);
  EXPECT_TRUE(c.fresh);
  const char* defaults[] = {"vwserver"};
  parsed = parse_command_line(1, defaults);
  EXPECT_EQ(std::get<ServerConfig>(parsed).db_path, "vworld-default.state.db");
  EXPECT_DOUBLE_EQ(std::get<ServerConfig>(parsed).checkpoint_interval, 1.0);
  const char* zero[] = {"vwserver", "--db", "x.db", "--checkpoint-interval", "0"};
  parsed = parse_command_line(5, zero);
  ASSERT_TRUE(std::holds_alternative<CommandLineExit>(parsed));
  EXPECT_NE(std::get<CommandLineExit>(parsed).message.find("--checkpoint-interval"),
            std::string::npos);
  // --fresh alone starts over on the default database.
  const char* lonely[] = {"vwserver", "--fresh"};
  parsed = parse_command_line(2, lonely);
  ASSERT_TRUE(std::holds_alternative<ServerConfig>(parsed));
  EXPECT_TRUE(std::get<ServerConfig>(parsed).fresh);
  EXPECT_EQ(std::get<ServerConfig>(parsed).db_path, "vworld-default.state.db");
  const char* help[] = {"vwserver", "--help"};
  parsed = parse_command_line(2, help);
  const std::string text = std::get<CommandLineExit>(parsed).message;
  for (const char* flag : {"--db", "--no-db", "--checkpoint-interval", "--fresh"}) {
    EXPECT_NE(text.find(flag), std::string::npos) << flag;
  }
}

TEST(Persistence, ServerRefusesABadDatabaseAndRestoresAGoodOne) {
  TempDir dir;
  spdlog::set_level(spdlog::level::warn);
  ServerConfig config;
  config.tcp_port = 0;
  config.udp_port = 0;
  config.stats_interval = 0;
  config.db_path = dir.file("junk.db");
  std::ofstream(config.db_path) << "this is not a database, not even close";
  {
    auto world = std::make_unique<World>();
    auto scene = scenes::build_default_world(*world);
    auto s = Server::create(config, std::move(world), *scene, {.handle_signals = false});
    ASSERT_FALSE(s);
    EXPECT_NE(s.error().message.find(config.db_path), std::string::npos) << s.error().message;
    EXPECT_NE(s.error().message.find("--fresh"), std::string::npos) << s.error().message;
  }
  // --fresh overwrites it; a clean stop writes the final checkpoint; the next start restores.
  config.fresh = true;
  config.checkpoint_interval = 0.05;
  Pose moved_to;
  {
    auto world = std::make_unique<World>();
    auto scene = scenes::build_default_world(*world);
    const ModelId box = *world->find("box_01");
    moved_to = Pose::translation({0.3f, 2.5f, 0.3f});
    ASSERT_TRUE(world->set_pose(box, moved_to));
    auto s = Server::create(config, std::move(world), *scene, {.handle_signals = false});
    ASSERT_TRUE(s) << s.error().message;
    (*s)->start();
    std::this_thread::sleep_for(1s);  // box_01 falls and lands
    const auto deadline = std::chrono::steady_clock::now() + 5s;
    while ((*s)->stats().checkpoints < 3 && std::chrono::steady_clock::now() < deadline) {
      std::this_thread::sleep_for(10ms);
    }
    EXPECT_GE((*s)->stats().checkpoints, 3u);
    EXPECT_EQ((*s)->stats().checkpoint_failures, 0u);
    EXPECT_GT((*s)->stats().last_checkpoint_ms, 0.0);
    (*s)->stop();
  }
  auto stored = read_state(config.db_path);
  ASSERT_TRUE(stored && *stored);
  EXPECT_EQ((*stored)->state.bodies.size(), 58u);
  config.fresh = false;
  auto world = std::make_unique<World>();
  auto scene = scenes::build_default_world(*world);
  World* raw = world.get();
  auto s = Server::create(config, std::move(world), *scene, {.handle_signals = false});
  ASSERT_TRUE(s) << s.error().message;
  // Restored before anything runs: box_01 is where the last checkpoint had it, not at 2.5 m
  // (it fell while the first server ran).
  WorldState now;
  capture_state(*raw, now);
  expect_same((*stored)->state, now);
  EXPECT_LT(raw->info(*raw->find("box_01"))->pose.p.y, 2.0f);
}

// ---- the vwserver binary, killed with SIGKILL ----

// Output and errors both: the tests read the persistence log lines.
struct Child : vwtest::ServerProcess {
  bool start(const std::vector<std::string>& args) { return ServerProcess::start(args, true); }
};

std::uint16_t start_on(Child& c, const std::string& db, const std::string& interval) {
  if (!c.start({"--db", db, "--checkpoint-interval", interval, "--tcp-port", "0", "--udp-port", "0",
                "--stats-interval", "0"})) {
    return 0;
  }
  auto m = c.wait_line(std::regex(R"(TCP 127\.0\.0\.1:(\d+))"), 20s);
  return m ? static_cast<std::uint16_t>(std::stoi((*m)[1].str())) : 0;
}

struct Seen {
  std::uint32_t tick = 0;
  Pose pose;
};

float distance(const Pose& a, const Pose& b) {
  return glm::length(a.p - b.p);
}
bool close_to(const Pose& a, const Pose& b) {  // within quantisation: 1 mm, 0.1 degree
  return distance(a, b) <= 1.5e-3f && angle_between(a.q, b.q) <= 0.1f * 3.14159265f / 180.0f;
}

TEST(PersistenceProcess, KillNineRestoresAStateAtMostOneIntervalOld) {
  TempDir dir;
  const std::string db = dir.file("world.db");
  constexpr double kInterval = 0.25;
  constexpr int kTickRate = 60;  // the default
  Child first;
  const std::uint16_t port = start_on(first, db, "0.25");
  ASSERT_NE(port, 0) << first.text;

  client::ClientOptions o;
  o.name = "pusher";
  o.interpolate = false;
  o.exact_poses = true;
  auto conn = client::Connection::connect({"127.0.0.1", port}, o);
  ASSERT_TRUE(conn) << conn.error().message;
  client::ClientSession& s = (*conn)->session();

  // The nearest dynamic body on the floor to our spawn point, and its bounding radius.
  const Pose spawn = s.spawn();
  // Small ones (light enough for a push to send them rolling) first.
  std::uint64_t target = 0;
  float best = 1e9f, radius = 0;
  Vec3 body{0};
  for (const float largest : {0.25f, 10.0f}) {
    for (const auto& [id, m] : s.models()) {
      if (m.kind != proto::ModelKind::Dynamic || !m.mesh) continue;
      const Pose p = s.latest_pose(id).value_or(m.catalogue_pose);
      const float d = glm::length(Vec3(p.p.x - spawn.p.x, 0, p.p.z - spawn.p.z));
      const float r = origin_radius(*m.mesh);
      if (p.p.y > 0.5f || d >= best || r > largest) continue;
      best = d;
      target = id;
      body = p.p;
      radius = r;
    }
    if (target != 0) break;
  }
  ASSERT_NE(target, 0u);
  const std::string target_name = s.models().at(target).name;

  // The script: walk the head (2 m/s) to above the body, lower the right hand beside it, push
  // it towards the middle of the room, push again, and keep watching.
  const AvatarPoses at_spawn = spawn_poses(spawn);
  const Vec3 dl = at_spawn.left.p - spawn.p, dr = at_spawn.right.p - spawn.p;
  const Vec3 above = body + Vec3(0, 0.9f, 0);
  const float walk = std::max(0.2f, glm::length(above - spawn.p) / 2.0f);
  const Vec3 hand_at = body + Vec3(0, radius + 0.12f, 0);
  Vec3 towards = Vec3(-body.x, 0, -body.z);
  towards = glm::length(towards) > 1e-3f ? glm::normalize(towards) : Vec3(1, 0, 0);

  std::map<std::string, std::vector<Seen>> seen;  // per model name, every snapshot's pose
  std::optional<std::uint32_t> last_tick;
  auto record = [&] {
    const auto t = s.latest_tick();
    if (!t || t == last_tick) return;
    last_tick = t;
    for (const auto& [id, m] : s.models()) {
      if (m.kind == proto::ModelKind::Stationary || is_avatar_name(m.name)) continue;
      seen[m.name].push_back({*t, s.latest_pose(id).value_or(m.catalogue_pose)});
    }
  };
  const auto t0 = std::chrono::steady_clock::now();
  auto elapsed = [&] {
    return std::chrono::duration<float>(std::chrono::steady_clock::now() - t0).count();
  };
  const float lower = 0.4f, push1 = walk + lower + 0.1f, push2 = push1 + 0.2f;
  // At a random moment of a checkpoint interval, while the pushed body rolls.
  std::mt19937 rng(std::random_device{}());
  const float kill_at = push2 + 0.3f + std::uniform_real_distribution<float>(0.0f, 0.3f)(rng);
  bool pushed1 = false, pushed2 = false;
  while (elapsed() < kill_at) {
    const float t = elapsed();
    const float a = std::min(1.0f, t / walk);
    Pose head{spawn.q, spawn.p + a * (above - spawn.p)};
    Pose left{spawn.q, head.p + dl}, right{spawn.q, head.p + dr};
    if (t > walk) {
      const float b = std::min(1.0f, (t - walk) / lower);
      right.p = head.p + dr + b * (hand_at - (head.p + dr));
    }
    s.set_head(head);
    s.set_hands(left, right);
    const auto now = client::Connection::now_us();
    if (!pushed1 && t >= push1) {
      pushed1 = s.push(proto::Hand::Right, target, 18.0f * towards + Vec3(0, 2, 0), now);
    }
    if (!pushed2 && t >= push2) {
      pushed2 = s.push(proto::Hand::Right, target, 18.0f * towards + Vec3(0, 2, 0), now);
    }
    (*conn)->poll(Ms(4));
    record();
  }
  first.kill9();
  // What the server sent before it died is still arriving.
  for (int i = 0; i < 30; ++i) {
    (*conn)->poll(Ms(5));
    record();
  }
  std::string events;
  for (const auto& e : s.take_events())
    events += std::string(event_name(e.kind)) + " " + e.reason + "\n";
  ASSERT_TRUE(last_tick);

  // The test can fail: bodies really moved before the kill.
  const auto& pushed_seen = seen[target_name];
  ASSERT_FALSE(pushed_seen.empty());
  const float pushed_moved = distance(pushed_seen.front().pose, pushed_seen.back().pose);
  ASSERT_GT(pushed_moved, 0.05f) << "the pushed body did not move; the push of '" << target_name
                                 << "' failed? " << pushed_seen.size() << " snapshots seen, ticks "
                                 << pushed_seen.front().tick << ".." << pushed_seen.back().tick
                                 << "\n"
                                 << events;

  // The database after kill -9: readable, and at most one interval (+ a few ticks) behind the
  // last snapshot the client received.
  EXPECT_EQ(sqlite_text(db, "PRAGMA integrity_check"), "ok");
  auto stored = read_state(db);
  ASSERT_TRUE(stored) << stored.error().message;
  ASSERT_TRUE(*stored);
  const StoredState& st = **stored;
  const std::uint32_t slack = 4;  // ticks: the capture runs at the end of a pump
  const std::uint32_t window = static_cast<std::uint32_t>(kInterval * kTickRate) + slack;
  EXPECT_LE(*last_tick - st.state.tick, window)
      << "db tick " << st.state.tick << ", last seen " << *last_tick;
  std::printf(
      "pushed '%s' (pushes accepted: %d, %d); it moved %.2f m; db tick %llu, "
      "last snapshot %u\n",
      target_name.c_str(), pushed1, pushed2, static_cast<double>(pushed_moved),
      static_cast<unsigned long long>(st.state.tick), *last_tick);
  EXPECT_EQ(st.state.bodies.size(), 58u);
  std::size_t compared = 0;
  for (const BodyRecord& r : st.state.bodies) {
    ASSERT_TRUE(seen.contains(r.name)) << r.name;
    const auto& v = seen[r.name];
    bool match = false;
    float nearest = 1e9f;
    for (const Seen& x : v) {
      if (x.tick + window < *last_tick) continue;
      nearest = std::min(nearest, distance(x.pose, r.pose));
      match = match || close_to(x.pose, r.pose);
    }
    EXPECT_TRUE(match) << r.name << ": restored pose is " << nearest
                       << " m from every pose seen in the last interval";
    ++compared;
  }
  EXPECT_EQ(compared, 58u);
  conn->reset();

  // Restart on the same database: every saved model is restored, nothing refused.
  Child second;
  const std::uint16_t port2 = start_on(second, db, "0.25");
  ASSERT_NE(port2, 0) << second.text;
  EXPECT_NE(second.text.find("restored 58 of 58 saved models"), std::string::npos) << second.text;
  EXPECT_EQ(second.text.find("not restored"), std::string::npos) << second.text;
  auto again = client::Connection::connect({"127.0.0.1", port2}, o);
  ASSERT_TRUE(again) << again.error().message;
  const float since_start =
      std::chrono::duration<float>(std::chrono::steady_clock::now() - second.started).count();
  std::map<std::string, const BodyRecord*> rows;
  float fastest = 0;  // of the bodies restored awake
  for (const BodyRecord& r : st.state.bodies) {
    rows[r.name] = &r;
    if (!r.sleeping) fastest = std::max(fastest, glm::length(r.linear_velocity));
  }
  const float fall = 0.5f * 9.81f * since_start * since_start + 0.05f;
  std::size_t woken = 0;
  for (const auto& [id, m] : (*again)->session().models()) {
    if (!rows.contains(m.name)) continue;
    const BodyRecord& r = *rows[m.name];
    const float moved = distance(m.catalogue_pose, r.pose);
    if (r.sleeping && !close_to(m.catalogue_pose, r.pose)) {
      // Asleep bodies stay put unless a body restored awake beside them (the pushed one,
      // rolling on) struck them before this client read the catalogue. Struck, a body leaves
      // at no more than twice the striker's speed.
      bool beside_an_awake_one = false;
      for (const BodyRecord& other : st.state.bodies) {
        beside_an_awake_one =
            beside_an_awake_one || (!other.sleeping && glm::length(other.pose.p - r.pose.p) < 1.0f);
      }
      EXPECT_TRUE(beside_an_awake_one)
          << m.name << " (asleep, no awake body near) is " << moved << " m away";
      EXPECT_LE(moved, 2.0f * fastest * since_start + fall) << m.name << " (asleep, woken)";
      ++woken;
    } else if (!r.sleeping) {  // it went on moving from the restored state, no faster than it was
      EXPECT_LE(moved, glm::length(r.linear_velocity) * since_start + fall) << m.name << " (awake)";
    }
  }
  std::printf("%zu bodies restored asleep were woken by an awake neighbour before the catalogue\n",
              woken);
  (*again)->close();
  ASSERT_EQ(kill(second.pid, SIGTERM), 0);
  EXPECT_EQ(second.wait_exit(10s), 0) << second.text;
  EXPECT_NE(second.text.find("final checkpoint of 58 models"), std::string::npos) << second.text;
}

TEST(PersistenceProcess, BadDatabasePathsRefuseTheStart) {
  TempDir dir;
  const std::string nowhere = dir.file("no/such/dir/world.db");
  auto r = vwtest::run(VWSERVER_PATH, "--db '" + nowhere + "' --tcp-port 0 --udp-port 0");
  EXPECT_EQ(r.status, 1);
  EXPECT_NE((r.out + r.err).find(nowhere), std::string::npos) << r.out << r.err;
  const std::string junk = dir.file("junk.db");
  std::ofstream(junk) << std::string(4096, 'z');
  r = vwtest::run(VWSERVER_PATH, "--db '" + junk + "' --tcp-port 0 --udp-port 0");
  EXPECT_EQ(r.status, 1);
  EXPECT_NE((r.out + r.err).find(junk), std::string::npos) << r.out << r.err;
  EXPECT_NE((r.out + r.err).find("--fresh"), std::string::npos) << r.out << r.err;
  r = vwtest::run(VWSERVER_PATH, "--db x.db --checkpoint-interval -1");
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.err.find("--checkpoint-interval"), std::string::npos) << r.err;
}

TEST(PersistenceProcess, KillLoopNeverCorruptsTheDatabase) {
  TempDir dir;
  const std::string db = dir.file("world.db");
  std::mt19937 rng(std::random_device{}());
  std::uniform_int_distribution<int> wait_ms(100, 800);
  const auto t0 = std::chrono::steady_clock::now();
  for (int i = 0; i < 8; ++i) {
    Child c;
    ASSERT_TRUE(c.start({"--db", db, "--checkpoint-interval", "0.05", "--tcp-port", "0",
                         "--udp-port", "0", "--stats-interval", "0"}));
    const auto until = std::chrono::steady_clock::now() + Ms(wait_ms(rng));
    while (std::chrono::steady_clock::now() < until) c.read_some(5);
    c.kill9();
    EXPECT_EQ(c.text.find("cannot start"), std::string::npos) << "run " << i << ":\n" << c.text;
  }
  EXPECT_LT(std::chrono::steady_clock::now() - t0, 20s);
  EXPECT_EQ(sqlite_text(db, "PRAGMA integrity_check"), "ok");
  auto stored = read_state(db);
  ASSERT_TRUE(stored) << stored.error().message;
  ASSERT_TRUE(*stored) << "no run got far enough to checkpoint";
  // The final start restores without error.
  Child last;
  const std::uint16_t port = start_on(last, db, "0.05");
  ASSERT_NE(port, 0) << last.text;
  EXPECT_EQ(last.text.find("not restored"), std::string::npos) << last.text;
  EXPECT_EQ(last.text.find("[error]"), std::string::npos) << last.text;
  EXPECT_NE(last.text.find("restored 58 of 58 saved models"), std::string::npos) << last.text;
  ASSERT_EQ(kill(last.pid, SIGTERM), 0);
  EXPECT_EQ(last.wait_exit(10s), 0) << last.text;
}

// ---- persistence by default, and databases that cannot be written ----

TEST(Persistence, DefaultDatabaseBesideTheWorldAndNoDb) {
  auto parse = [](std::vector<const char*> args) {
    args.insert(args.begin(), "vwserver");
    return parse_command_line(static_cast<int>(args.size()), args.data());
  };
  auto db_of = [&](std::vector<const char*> args) {
    auto parsed = parse(std::move(args));
    return std::holds_alternative<ServerConfig>(parsed) ? std::get<ServerConfig>(parsed).db_path
                                                        : std::string("(exit)");
  };
  EXPECT_EQ(db_of({}), "vworld-default.state.db");
  EXPECT_EQ(db_of({"--scene", "large"}), "vworld-large.state.db");
  const std::string world = std::string(VW_TEST_DATA) + "/worlds/room.json";
  EXPECT_EQ(db_of({"--world", world.c_str()}), std::string(VW_TEST_DATA) + "/worlds/room.state.db");
  EXPECT_EQ(db_of({"--db", "/tmp/mine.db"}), "/tmp/mine.db");
  EXPECT_EQ(db_of({"--no-db"}), "");
  // --no-db with any database flag is a contradiction, named.
  const std::vector<std::vector<const char*>> contradictions = {
      {"--no-db", "--db", "x.db"},
      {"--no-db", "--fresh"},
      {"--no-db", "--checkpoint-interval", "2"}};
  for (const auto& bad : contradictions) {
    auto parsed = parse(bad);
    ASSERT_TRUE(std::holds_alternative<CommandLineExit>(parsed)) << bad[1];
    const auto& e = std::get<CommandLineExit>(parsed);
    EXPECT_EQ(e.status, 2);
    EXPECT_NE(e.message.find("--no-db"), std::string::npos) << e.message;
    EXPECT_NE(e.message.find(bad[1]), std::string::npos) << e.message;
  }
}

// The main job without --db: it keeps its state beside its world file, and a restart finds a
// body where the last run left it (a crate dropped from 2 m that came to rest on the floor).
TEST(PersistenceProcess, MainJobRestartKeepsAMovedBody) {
  TempDir dir;
  const std::string world = dir.file("drop.json");
  std::ofstream(world) << R"({"version": 1, "name": "drop", "gravity": [0, -9.81, 0],
    "meshes": {"slab": {"primitive": "box", "half_extents": [4, 0.25, 4]},
               "crate": {"primitive": "box", "half_extents": [0.25, 0.25, 0.25]}},
    "models": [{"name": "floor", "mesh": "slab", "kind": "stationary", "pose": {"p": [0, -0.25, 0]}},
               {"name": "crate", "mesh": "crate", "kind": "dynamic", "pose": {"p": [1, 2, 0]}}]})";
  const std::string db = dir.file("drop.state.db");
  const std::vector<std::string> args = {"--world",    world, "--tcp-port",       "0",
                                         "--udp-port", "0",   "--stats-interval", "0"};
  Child first;
  ASSERT_TRUE(first.start(args));
  ASSERT_TRUE(first.wait_line(std::regex(R"(TCP 127\.0\.0\.1:\d+)"), 20s)) << first.text;
  EXPECT_NE(first.text.find("'" + db + "' holds no state yet"), std::string::npos) << first.text;
  std::this_thread::sleep_for(2500ms);  // it falls 2 m in 0.6 s, then settles
  ASSERT_EQ(kill(first.pid, SIGTERM), 0);
  EXPECT_EQ(first.wait_exit(10s), 0) << first.text;
  auto stored = read_state(db);
  ASSERT_TRUE(stored) << stored.error().message;
  ASSERT_TRUE(*stored) << "nothing saved beside the world";
  ASSERT_EQ((*stored)->state.bodies.size(), 1u);
  const Vec3 rest = (*stored)->state.bodies[0].pose.p;
  EXPECT_LT(rest.y, 0.5f) << "the crate never fell";

  Child second;
  ASSERT_TRUE(second.start(args));
  const auto m = second.wait_line(std::regex(R"(TCP 127\.0\.0\.1:(\d+))"), 20s);
  ASSERT_TRUE(m) << second.text;
  EXPECT_NE(second.text.find("restored 1 of 1 saved models from '" + db + "'"), std::string::npos)
      << second.text;
  client::ClientOptions o;
  o.name = "look";
  o.exact_poses = true;
  auto conn = client::Connection::connect(
      {"127.0.0.1", static_cast<std::uint16_t>(std::stoi((*m)[1].str()))}, o);
  ASSERT_TRUE(conn) << conn.error().message;
  bool found = false;
  for (const auto& [id, model] : (*conn)->session().models()) {
    if (model.name != "crate") continue;
    found = true;
    EXPECT_LT(glm::length(model.catalogue_pose.p - rest), 0.05f)
        << "the restart put the crate back at y " << model.catalogue_pose.p.y;
  }
  EXPECT_TRUE(found);
  (*conn)->close();
  ASSERT_EQ(kill(second.pid, SIGTERM), 0);
  EXPECT_EQ(second.wait_exit(10s), 0) << second.text;
  // --no-db: nothing is read or written.
  Child none;
  std::vector<std::string> no_db = args;
  no_db.push_back("--no-db");
  ASSERT_TRUE(none.start(no_db));
  ASSERT_TRUE(none.wait_line(std::regex(R"(TCP 127\.0\.0\.1:\d+)"), 20s)) << none.text;
  EXPECT_EQ(none.text.find("persistence"), std::string::npos) << none.text;
  ASSERT_EQ(kill(none.pid, SIGTERM), 0);
  EXPECT_EQ(none.wait_exit(10s), 0) << none.text;
}

// What an operator reads when the database cannot be written: the path, the OS's reason and
// the real fix, never --fresh (which cannot help). As root, permission bits do not stop writes:
// a path through a regular file does (ENOTDIR), always; a read-only mount (EROFS) does, where
// the test may make one (a private mount namespace: unshare -m).
void expect_unwritable_message(const std::string& message, const std::string& path,
                               const std::string& reason) {
  EXPECT_NE(message.find(path), std::string::npos) << message;
  EXPECT_NE(message.find(reason), std::string::npos) << message;
  EXPECT_NE(message.find("--db PATH"), std::string::npos) << message;
  EXPECT_NE(message.find("--no-db"), std::string::npos) << message;
  EXPECT_NE(message.find("--fresh cannot help"), std::string::npos) << message;
  EXPECT_EQ(message.find("start with --fresh"), std::string::npos) << message;
}

TEST(Persistence, UnwritablePlacesNameTheReasonAndTheFix) {
  TempDir dir;
  const std::string file = dir.file("plain");
  std::ofstream(file) << "not a directory";
  const std::string under = file + "/world.db";
  auto cp = Checkpointer::open(under, "test", false);
  ASSERT_FALSE(cp);
  expect_unwritable_message(cp.error().message, under, "Not a directory");
}

TEST(PersistenceProcess, ReadOnlyMountIsNotAFreshProblem) {
  if (std::system("unshare -m --propagation private true >/dev/null 2>&1") != 0) {
    GTEST_SKIP() << "no private mount namespace here (unshare -m): the ENOTDIR case above stands";
  }
  TempDir dir;
  const std::string db = dir.file("world.db");
  {  // a good database, written while the directory was writable
    auto cp = Checkpointer::open(db, "default", false);
    ASSERT_TRUE(cp) << cp.error().message;
    WorldState st;
    st.tick = 1;
    ASSERT_TRUE((*cp)->flush(st));
  }
  const std::string d = dir.path.string();
  // The directory remounted read-only for vwserver alone; `timeout` bounds it if it ever starts.
  auto in_ro = [&](const std::string& flags) {
    return vwtest::run("timeout", "20 unshare -m --propagation private sh -c \"mount --bind '" + d +
                                      "' '" + d + "' && mount -o remount,bind,ro '" + d +
                                      "' && exec '" + VWSERVER_PATH + "' " + flags + "\"");
  };
  for (const std::string& path : {db, dir.file("new.db")}) {  // an existing database, a new one
    const auto r = in_ro("--db '" + path + "' --tcp-port 0 --udp-port 0 --stats-interval 0");
    EXPECT_EQ(r.status, 1) << r.out << r.err;
    expect_unwritable_message(r.out + r.err, path, "Read-only file system");
  }
}

}  // namespace
