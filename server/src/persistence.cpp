#include "vw/server/persistence.hpp"

#include <sqlite3.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <type_traits>
#include <utility>

#include <spdlog/spdlog.h>

namespace vw::server {

namespace {

// Durability: WAL with synchronous=NORMAL. A commit is in the WAL file (the OS page cache) when
// COMMIT returns, so a kill -9 of the server loses nothing that was committed, and SQLite's WAL
// recovery never leaves a torn transaction behind: after kill -9 a restart finds the last
// checkpoint, at most one interval old. Only a power loss or an OS crash can lose the last few
// commits (never corrupting the file); FULL would fsync on every commit for that, which is
// worth nothing to a world that is checkpointed again within a second.
constexpr const char* kSchema =
    "CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY NOT NULL, value) WITHOUT ROWID;"
    "CREATE TABLE IF NOT EXISTS bodies ("
    " name TEXT PRIMARY KEY NOT NULL, kind TEXT NOT NULL,"
    " qw REAL NOT NULL, qx REAL NOT NULL, qy REAL NOT NULL, qz REAL NOT NULL,"
    " px REAL NOT NULL, py REAL NOT NULL, pz REAL NOT NULL,"
    " vx REAL NOT NULL, vy REAL NOT NULL, vz REAL NOT NULL,"
    " wx REAL NOT NULL, wy REAL NOT NULL, wz REAL NOT NULL,"
    " sleeping INTEGER NOT NULL) WITHOUT ROWID;";

std::string db_name(const std::string& path) {
  return "database '" + path + "'";
}

std::string db_error(sqlite3* db) {
  return db ? sqlite3_errmsg(db) : "out of memory";
}

const char* kind_name(ModelKind k) {
  return k == ModelKind::Kinematic ? "kinematic" : "dynamic";
}

std::int64_t unix_ms() {
  return std::chrono::duration_cast<std::chrono::milliseconds>(
             std::chrono::system_clock::now().time_since_epoch())
      .count();
}

// A statement that finalizes itself.
struct Stmt {
  sqlite3_stmt* s = nullptr;
  Stmt() = default;
  Stmt(const Stmt&) = delete;
  Stmt& operator=(const Stmt&) = delete;
  ~Stmt() { sqlite3_finalize(s); }
  int prepare(sqlite3* db, const char* sql, bool persistent = false) {
    return sqlite3_prepare_v3(db, sql, -1, persistent ? SQLITE_PREPARE_PERSISTENT : 0, &s, nullptr);
  }
};

struct Db {
  sqlite3* db = nullptr;
  ~Db() { sqlite3_close(db); }
  sqlite3* release() { return std::exchange(db, nullptr); }
};

int exec(sqlite3* db, const char* sql) {
  return sqlite3_exec(db, sql, nullptr, nullptr, nullptr);
}

// The single text value of a one-row query, or nullopt (rc says why).
std::optional<std::string> query_text(sqlite3* db, const char* sql, int& rc) {
  Stmt st;
  rc = st.prepare(db, sql);
  if (rc != SQLITE_OK) return std::nullopt;
  rc = sqlite3_step(st.s);
  if (rc != SQLITE_ROW) {
    if (rc == SQLITE_DONE) rc = SQLITE_OK;
    return std::nullopt;
  }
  rc = SQLITE_OK;
  const unsigned char* t = sqlite3_column_text(st.s, 0);
  return std::string(t ? reinterpret_cast<const char*>(t) : "");
}

// Why the OS will not let SQLite write the database (the file, or its directory, where the WAL
// and shared-memory files go), or empty. access() answers for this process: root passes
// permission bits but not a read-only mount (EROFS) or a path through a regular file (ENOTDIR:
// hence "dir/.", which also names a regular file as what it is).
std::string unwritable(const std::string& path) {
  const std::filesystem::path dir = std::filesystem::path(path).parent_path();
  const std::string d = dir.empty() ? "." : dir.string();
  auto fix = [](const std::string& what, int error) {
    return what + ": " + std::strerror(error) +
           "; --fresh cannot help: use a writable directory (mount it read-write or fix its "
           "permissions), pick another --db PATH, or run with --no-db";
  };
  if (::access((d + "/.").c_str(), W_OK | X_OK) != 0) {
    const int error = errno;
    return fix("its directory '" + d + "' is not writable", error);
  }
  std::error_code ec;
  if (std::filesystem::exists(path, ec) && ::access(path.c_str(), R_OK | W_OK) != 0) {
    const int error = errno;
    return fix("the file is not writable", error);
  }
  return {};
}

// An error about what the file holds: --fresh (start over) or another --db fixes it, unless the
// file cannot be written at all, which only a writable place does.
std::string suggest_fresh(const std::string& path, const std::string& what) {
  if (const std::string why = unwritable(path); !why.empty()) {
    return db_name(path) + ": " + what + "; " + why;
  }
  return db_name(path) + ": " + what +
         " (start with --fresh to overwrite it, or pick another --db)";
}

// An error opening or writing the file: the OS's reason and the fix when there is one.
std::string cannot_write(const std::string& path, const std::string& what) {
  const std::string why = unwritable(path);
  return db_name(path) + ": " + what + (why.empty() ? "" : "; " + why);
}

bool finite3(const Vec3& v) {
  return std::isfinite(v.x) && std::isfinite(v.y) && std::isfinite(v.z);
}

}  // namespace

bool is_avatar_name(std::string_view name) {
  constexpr std::string_view prefix = "avatar_";
  if (!name.starts_with(prefix)) return false;
  const auto slash = name.find('/');
  if (slash == std::string_view::npos || slash == prefix.size()) return false;
  for (std::size_t i = prefix.size(); i < slash; ++i) {
    if (name[i] < '0' || name[i] > '9') return false;
  }
  const std::string_view part = name.substr(slash + 1);
  return part == "head" || part == "left_hand" || part == "right_hand";
}

void capture_state(const World& world, WorldState& out) {
  out.tick = world.tick();
  std::size_t n = 0;
  for (ModelId id : world.models()) {
    const auto info = world.info(id);
    if (!info || info->kind == ModelKind::Stationary || is_avatar_name(info->name)) continue;
    if (n == out.bodies.size()) out.bodies.emplace_back();
    BodyRecord& r = out.bodies[n++];
    r.name.assign(info->name);
    r.kind = info->kind;
    r.pose = info->pose;
    r.linear_velocity = info->linear_velocity;
    r.angular_velocity = info->angular_velocity;
    r.sleeping = info->sleeping;
  }
  out.bodies.resize(n);
}

// ---- reading ----

Result<std::optional<StoredState>> read_state(const std::string& path) {
  std::error_code ec;
  if (!std::filesystem::exists(path, ec)) return std::optional<StoredState>{};
  if (std::filesystem::is_directory(path, ec)) return fail(db_name(path) + ": is a directory");
  if (std::filesystem::file_size(path, ec) == 0 && !ec) return std::optional<StoredState>{};
  Db db;
  // Read-write (never create): opening a WAL database may need to recover its WAL.
  if (sqlite3_open_v2(path.c_str(), &db.db, SQLITE_OPEN_READWRITE, nullptr) != SQLITE_OK) {
    return fail(cannot_write(path, "cannot open: " + db_error(db.db)));
  }
  sqlite3_busy_timeout(db.db, 2000);
  int rc = SQLITE_OK;
  const auto check = query_text(db.db, "PRAGMA quick_check", rc);
  if (rc != SQLITE_OK) {
    return fail(suggest_fresh(path, rc == SQLITE_NOTADB ? "the file is not a database"
                                                        : "cannot read: " + db_error(db.db)));
  }
  if (check && *check != "ok")
    return fail(suggest_fresh(path, "the database is corrupt: " + *check));
  const auto tables = query_text(
      db.db,
      "SELECT count(*) FROM sqlite_master WHERE type = 'table' AND name IN ('meta', 'bodies')", rc);
  const auto all = query_text(db.db, "SELECT count(*) FROM sqlite_master", rc);
  if (rc != SQLITE_OK) return fail(suggest_fresh(path, "cannot read: " + db_error(db.db)));
  if (all && *all == "0") return std::optional<StoredState>{};  // an empty database
  if (!tables || *tables != "2") {
    return fail(suggest_fresh(path, "not a vwserver database (no 'meta' and 'bodies' tables)"));
  }
  StoredState out;
  const auto version = query_text(db.db, "SELECT value FROM meta WHERE key = 'schema_version'", rc);
  if (!version) return fail(suggest_fresh(path, "not a vwserver database (no schema version)"));
  out.schema_version = std::atoi(version->c_str());
  if (out.schema_version != kPersistenceSchemaVersion) {
    return fail(suggest_fresh(path, "schema version " + *version + ", this server reads version " +
                                        std::to_string(kPersistenceSchemaVersion)));
  }
  const auto tick = query_text(db.db, "SELECT value FROM meta WHERE key = 'tick'", rc);
  if (!tick) return std::optional<StoredState>{};  // opened, never checkpointed
  out.state.tick = std::strtoull(tick->c_str(), nullptr, 10);
  out.world = query_text(db.db, "SELECT value FROM meta WHERE key = 'world'", rc).value_or("");
  out.written_unix_ms =
      std::atoll(query_text(db.db, "SELECT value FROM meta WHERE key = 'written_unix_ms'", rc)
                     .value_or("0")
                     .c_str());

  Stmt st;
  if (st.prepare(db.db,
                 "SELECT name, kind, qw, qx, qy, qz, px, py, pz, vx, vy, vz, wx, wy, wz, sleeping "
                 "FROM bodies ORDER BY name") != SQLITE_OK) {
    return fail(suggest_fresh(path, "cannot read the bodies: " + db_error(db.db)));
  }
  while ((rc = sqlite3_step(st.s)) == SQLITE_ROW) {
    const unsigned char* name = sqlite3_column_text(st.s, 0);
    const unsigned char* kind = sqlite3_column_text(st.s, 1);
    BodyRecord r;
    r.name = name ? reinterpret_cast<const char*>(name) : "";
    std::string why;
    float f[13];
    for (int i = 0; i < 13; ++i) {
      const int type = sqlite3_column_type(st.s, 2 + i);
      // SQLite stores a NaN as NULL: a NULL here is a NaN that was written.
      if (type != SQLITE_FLOAT && type != SQLITE_INTEGER) {
        why = "a value is not a number";
        break;
      }
      f[i] = static_cast<float>(sqlite3_column_double(st.s, 2 + i));
    }
    const std::string k = kind ? reinterpret_cast<const char*>(kind) : "";
    if (why.empty()) {
      r.pose.q = Quat{f[0], f[1], f[2], f[3]};
      r.pose.p = Vec3(f[4], f[5], f[6]);
      r.linear_velocity = Vec3(f[7], f[8], f[9]);
      r.angular_velocity = Vec3(f[10], f[11], f[12]);
      r.sleeping = sqlite3_column_int(st.s, 15) != 0;
      if (k == "dynamic") {
        r.kind = ModelKind::Dynamic;
      } else if (k == "kinematic") {
        r.kind = ModelKind::Kinematic;
      } else {
        why = "unknown kind '" + k + "'";
      }
    }
    if (why.empty()) {
      bool finite = finite3(r.pose.p) && finite3(r.linear_velocity) && finite3(r.angular_velocity);
      for (int i = 0; i < 4; ++i) finite = finite && std::isfinite(f[i]);
      if (!finite) {
        why = "a value is not finite";
      } else if (std::fabs(r.pose.q.norm() - 1.0f) > 1e-4f) {
        why =
            "the rotation is not a unit quaternion (norm " + std::to_string(r.pose.q.norm()) + ")";
      } else if (r.name.empty()) {
        why = "no name";
      }
    }
    if (!why.empty()) {
      spdlog::warn("{}: skipping the row of '{}': {}", db_name(path), r.name, why);
      out.bad_rows.push_back("row '" + r.name + "': " + why);
      continue;
    }
    out.state.bodies.push_back(std::move(r));
  }
  if (rc != SQLITE_DONE) {
    return fail(suggest_fresh(path, "cannot read the bodies: " + db_error(db.db)));
  }
  return std::optional<StoredState>(std::move(out));
}

RestoreReport apply_state(World& world, const WorldState& state) {
  RestoreReport rep;
  std::vector<std::uint8_t> has_row;
  auto not_restored = [&rep](const std::string& name, const std::string& why) {
    spdlog::warn("persistence: '{}' not restored: {}", name, why);
    rep.not_restored.push_back(name + ": " + why);
  };
  std::vector<ModelId> restored_ids;
  for (const BodyRecord& r : state.bodies) {
    if (is_avatar_name(r.name)) continue;  // never written; an avatar is made per client
    const auto id = world.find(r.name);
    if (!id) {
      not_restored(r.name, "no model of that name in the world");
      continue;
    }
    const auto info = world.info(*id);
    if (info->kind == ModelKind::Stationary) {
      not_restored(r.name, "the model is stationary now");
      continue;
    }
    const bool sleeping = r.sleeping && info->kind == ModelKind::Dynamic;
    if (auto ok =
            world.set_body_state(*id, r.pose, r.linear_velocity, r.angular_velocity, sleeping);
        !ok) {
      not_restored(r.name, ok.error().message);
      continue;
    }
    restored_ids.push_back(*id);
    ++rep.restored;
  }
  std::sort(restored_ids.begin(), restored_ids.end(),
            [](ModelId a, ModelId b) { return a.slot() < b.slot(); });
  for (ModelId id : world.models()) {
    const auto info = world.info(id);
    if (!info || info->kind == ModelKind::Stationary || is_avatar_name(info->name)) continue;
    const bool found = std::binary_search(restored_ids.begin(), restored_ids.end(), id,
                                          [](ModelId a, ModelId b) { return a.slot() < b.slot(); });
    if (!found) ++rep.from_world_file;
  }
  if (rep.from_world_file > 0) {
    spdlog::info("persistence: {} movable models have no saved state; they start from the world",
                 rep.from_world_file);
  }
  return rep;
}

// ---- writing ----

struct Checkpointer::Statements {
  Stmt begin, commit, rollback, clear, insert, meta;
};

Result<std::unique_ptr<Checkpointer>> Checkpointer::open(const std::string& path,
                                                         std::string world_identity, bool fresh) {
  if (path.empty()) return fail("--db: the database path is empty");
  std::error_code ec;
  if (std::filesystem::is_directory(path, ec)) return fail(db_name(path) + ": is a directory");
  auto try_open = [&](Db& db) -> Result<void> {
    if (sqlite3_open_v2(path.c_str(), &db.db, SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE,
                        nullptr) != SQLITE_OK) {
      return fail(cannot_write(path, "cannot open for writing: " + db_error(db.db)));
    }
    sqlite3_busy_timeout(db.db, 2000);
    sqlite3_extended_result_codes(db.db, 1);
    if (sqlite3_db_readonly(db.db, "main") == 1) {
      return fail(cannot_write(path, "cannot open for writing: the file is read-only"));
    }
    int rc = SQLITE_OK;
    const auto mode = query_text(db.db, "PRAGMA journal_mode=WAL", rc);
    if (rc != SQLITE_OK) {
      return fail(rc == SQLITE_NOTADB ? suggest_fresh(path, "the file is not a database")
                                      : cannot_write(path, "cannot use: " + db_error(db.db)));
    }
    if (!mode || *mode != "wal") {
      return fail(cannot_write(
          path, "cannot switch to WAL mode (journal mode " + mode.value_or("?") + ")"));
    }
    // See kSchema's comment for why NORMAL is enough in WAL mode.
    if (exec(db.db, "PRAGMA synchronous=NORMAL") != SQLITE_OK ||
        exec(db.db, "BEGIN IMMEDIATE") != SQLITE_OK) {
      return fail(cannot_write(path, db_error(db.db)));
    }
    std::string err;
    if (exec(db.db, kSchema) != SQLITE_OK) err = db_error(db.db);
    if (err.empty()) {
      const auto version =
          query_text(db.db, "SELECT value FROM meta WHERE key='schema_version'", rc);
      if (version && std::atoi(version->c_str()) != kPersistenceSchemaVersion && !fresh) {
        exec(db.db, "ROLLBACK");
        return fail(suggest_fresh(path, "schema version " + *version + ", this server writes " +
                                            std::to_string(kPersistenceSchemaVersion)));
      }
      if (fresh && (exec(db.db, "DELETE FROM bodies") != SQLITE_OK ||
                    exec(db.db, "DELETE FROM meta") != SQLITE_OK)) {
        err = db_error(db.db);
      }
    }
    if (err.empty()) {
      const std::string sql =
          "INSERT OR REPLACE INTO meta (key, value) VALUES ('schema_version', " +
          std::to_string(kPersistenceSchemaVersion) + ")";
      if (exec(db.db, sql.c_str()) != SQLITE_OK || exec(db.db, "COMMIT") != SQLITE_OK) {
        err = db_error(db.db);
      }
    }
    if (!err.empty()) {
      exec(db.db, "ROLLBACK");
      return fail(cannot_write(path, "cannot create the schema: " + err));
    }
    return {};
  };
  auto db = std::make_unique<Db>();
  auto ok = try_open(*db);
  if (!ok && fresh && sqlite3_errcode(db->db) == SQLITE_NOTADB) {
    // --fresh over a file that is not a database: replace it.
    spdlog::warn("{}: not a database; --fresh replaces it", db_name(path));
    db = std::make_unique<Db>();
    for (const char* suffix : {"", "-wal", "-shm"}) std::filesystem::remove(path + suffix, ec);
    ok = try_open(*db);
  }
  if (!ok) return std::unexpected(ok.error());

  std::unique_ptr<Checkpointer> c(new Checkpointer(path, std::move(world_identity), db->db));
  Statements& s = *c->stmts_;
  sqlite3* h = db->db;
  const bool prepared =
      s.begin.prepare(h, "BEGIN IMMEDIATE", true) == SQLITE_OK &&
      s.commit.prepare(h, "COMMIT", true) == SQLITE_OK &&
      s.rollback.prepare(h, "ROLLBACK", true) == SQLITE_OK &&
      s.clear.prepare(h, "DELETE FROM bodies", true) == SQLITE_OK &&
      s.insert.prepare(h,
                       "INSERT OR REPLACE INTO bodies (name, kind, qw, qx, qy, qz, px, py, pz, "
                       "vx, vy, vz, wx, wy, wz, sleeping) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, "
                       "?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16)",
                       true) == SQLITE_OK &&
      s.meta.prepare(h, "INSERT OR REPLACE INTO meta (key, value) VALUES (?1, ?2)", true) ==
          SQLITE_OK;
  if (!prepared) {
    const std::string err = db_error(h);
    c->stmts_.reset();
    db.reset();  // closes after the statements are finalized
    c->db_ = nullptr;
    return fail(db_name(path) + ": cannot prepare statements: " + err);
  }
  db->release();
  c->thread_ = std::thread([raw = c.get()] { raw->loop(); });
  return c;
}

Checkpointer::Checkpointer(std::string path, std::string world, sqlite3* db)
    : path_(std::move(path)),
      world_(std::move(world)),
      db_(db),
      stmts_(std::make_unique<Statements>()) {}

Checkpointer::~Checkpointer() {
  {
    std::lock_guard lock(mutex_);
    stop_ = true;
  }
  wake_.notify_all();
  if (thread_.joinable()) thread_.join();
  stmts_.reset();
  sqlite3_close(db_);
}

void Checkpointer::submit(WorldState& state) {
  {
    std::lock_guard lock(mutex_);
    if (has_pending_) ++finished_;  // the waiting one is replaced, never written
    std::swap(pending_, state);
    has_pending_ = true;
    ++submitted_;
  }
  wake_.notify_one();
}

Result<void> Checkpointer::flush(WorldState& state) {
  std::unique_lock lock(mutex_);
  if (has_pending_) ++finished_;
  std::swap(pending_, state);
  has_pending_ = true;
  const std::uint64_t mine = ++submitted_;
  wake_.notify_one();
  done_.wait(lock, [&] { return finished_ >= mine || stop_; });
  if (finished_ < mine) return fail(db_name(path_) + ": the writer stopped");
  if (last_error_) return std::unexpected(*last_error_);
  return {};
}

CheckpointStats Checkpointer::stats() const {
  return {checkpoints_.load(), failures_.load(), last_ms_.load()};
}

void Checkpointer::loop() {
  std::unique_lock lock(mutex_);
  for (;;) {
    wake_.wait(lock, [&] { return stop_ || has_pending_; });
    if (stop_) break;
    std::swap(writing_, pending_);
    has_pending_ = false;
    lock.unlock();
    const auto t0 = std::chrono::steady_clock::now();
    auto ok = write(writing_);
    const double ms =
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    if (ok) {
      last_ms_.store(ms);
      checkpoints_.fetch_add(1);
    } else {
      failures_.fetch_add(1);
      ++failures_since_log_;
      const std::int64_t now = unix_ms();
      if (now >= next_failure_log_ms_) {  // at most one line per 10 s
        spdlog::error("checkpoint failed: {} ({} failures since the last message)",
                      ok.error().message, failures_since_log_);
        failures_since_log_ = 0;
        next_failure_log_ms_ = now + 10'000;
      }
    }
    lock.lock();
    ++finished_;
    if (ok) {
      last_error_.reset();
    } else {
      last_error_ = ok.error();
    }
    done_.notify_all();
  }
  done_.notify_all();
}

Result<void> Checkpointer::write(const WorldState& state) {
  Statements& s = *stmts_;
  auto step = [&](Stmt& st) {
    const int rc = sqlite3_step(st.s);
    sqlite3_reset(st.s);
    return rc == SQLITE_DONE || rc == SQLITE_ROW;
  };
  auto failed = [&](const char* what) -> Result<void> {
    const std::string err = db_error(db_);
    if (!sqlite3_get_autocommit(db_)) step(s.rollback);
    return fail(cannot_write(path_, std::string(what) + ": " + err));
  };
  if (!step(s.begin)) return failed("begin");
  if (!step(s.clear)) return failed("delete");
  for (const BodyRecord& r : state.bodies) {
    sqlite3_stmt* st = s.insert.s;
    sqlite3_bind_text(st, 1, r.name.data(), static_cast<int>(r.name.size()), SQLITE_STATIC);
    sqlite3_bind_text(st, 2, kind_name(r.kind), -1, SQLITE_STATIC);
    const float f[13] = {r.pose.q.a,          r.pose.q.b,           r.pose.q.c,
                         r.pose.q.d,          r.pose.p.x,           r.pose.p.y,
                         r.pose.p.z,          r.linear_velocity.x,  r.linear_velocity.y,
                         r.linear_velocity.z, r.angular_velocity.x, r.angular_velocity.y,
                         r.angular_velocity.z};
    // float -> double -> float is exact: the rows restore bit for bit.
    for (int i = 0; i < 13; ++i) sqlite3_bind_double(st, 3 + i, static_cast<double>(f[i]));
    sqlite3_bind_int(st, 16, r.sleeping ? 1 : 0);
    const bool ok = step(s.insert);
    sqlite3_clear_bindings(st);
    if (!ok) return failed(("insert '" + r.name + "'").c_str());
  }
  auto meta = [&](const char* key, auto value) {
    sqlite3_stmt* st = s.meta.s;
    sqlite3_bind_text(st, 1, key, -1, SQLITE_STATIC);
    if constexpr (std::is_pointer_v<decltype(value)>) {
      sqlite3_bind_text(st, 2, value->data(), static_cast<int>(value->size()), SQLITE_STATIC);
    } else {
      sqlite3_bind_int64(st, 2, static_cast<sqlite3_int64>(value));
    }
    const bool ok = step(s.meta);
    sqlite3_clear_bindings(st);
    return ok;
  };
  if (!meta("tick", state.tick) || !meta("written_unix_ms", unix_ms()) || !meta("world", &world_) ||
      !meta("bodies", state.bodies.size()) || !meta("schema_version", kPersistenceSchemaVersion)) {
    return failed("meta");
  }
  if (!step(s.commit)) return failed("commit");
  return {};
}

}  // namespace vw::server
