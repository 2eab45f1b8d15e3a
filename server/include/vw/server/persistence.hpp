#pragma once
// Persistence of the world's dynamic state in SQLite (WAL): pose, velocities and sleep of every
// movable model that is not an avatar, by model name. Not persisted: avatars (the server makes
// them per client), who holds what, kinematic targets, contact caches, sessions.
//
//   tick thread                       writer thread (Checkpointer)
//   capture_state(world, buf)  -->    one transaction per checkpoint
//   checkpointer->submit(buf)         (the newest state replaces a waiting one; never a queue)
//
// On start: read_state(path) -> apply_state(world, state), before the network opens.
// docs/OPERATIONS.md describes the schema and the guarantees.

#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <string_view>
#include <thread>
#include <vector>

#include "vw/geometry/pose.hpp"
#include "vw/geometry/types.hpp"
#include "vw/world/world.hpp"

struct sqlite3;

namespace vw::server {

inline constexpr int kPersistenceSchemaVersion = 1;

// The models the server makes per client (authority.cpp add_avatar): "avatar_<n>/head",
// "avatar_<n>/left_hand", "avatar_<n>/right_hand". Never persisted.
bool is_avatar_name(std::string_view name);

struct BodyRecord {
  std::string name;
  ModelKind kind = ModelKind::Dynamic;
  Pose pose;
  Vec3 linear_velocity{0.0f}, angular_velocity{0.0f};
  bool sleeping = false;
};

// One checkpoint: a plain copy, no pointers into the World.
struct WorldState {
  std::uint64_t tick = 0;
  std::vector<BodyRecord> bodies;
};

// Copies the state of every movable, non-avatar model into `out` (reusing its memory).
void capture_state(const World& world, WorldState& out);

// What a database holds, as read by read_state.
struct StoredState {
  WorldState state;
  std::string world;  // the identity it was written for: a world file path, or "default"
  std::int64_t written_unix_ms = 0;
  int schema_version = 0;
  std::vector<std::string> bad_rows;  // "row 'name': why", skipped (already logged)
};

// Reads the last checkpoint in `path`. nullopt: there is nothing to restore (no file, an empty
// database, or one that was never checkpointed). An error names the file and what is wrong (not
// a database, a different schema, corrupt pages) and suggests --fresh. A bad row (NaN, a
// non-unit rotation, an unknown kind) is logged, listed in bad_rows and skipped.
Result<std::optional<StoredState>> read_state(const std::string& path);

struct RestoreReport {
  std::size_t restored = 0;
  std::vector<std::string> not_restored;  // "name: why" (gone, now stationary, bad state)
  std::size_t from_world_file = 0;        // movable models with no row
};
// Reconciles by model name: rows whose model exists and is movable set its state
// (World::set_body_state); the others are logged (one warning each) and reported.
RestoreReport apply_state(World& world, const WorldState& state);

struct CheckpointStats {
  std::uint64_t checkpoints = 0, failures = 0;
  double last_ms = 0;  // the last successful write, in milliseconds
};

// The writer: owns the database connection and one thread. submit() never blocks on the write.
class Checkpointer {
 public:
  // Opens (creating it when needed) the database at `path` in WAL mode with the schema.
  // fresh: whatever is there is dropped (a file that is not a database is replaced).
  // Errors name the path.
  static Result<std::unique_ptr<Checkpointer>> open(const std::string& path,
                                                    std::string world_identity, bool fresh);
  ~Checkpointer();  // finishes the write in progress (a waiting state is dropped), closes
  Checkpointer(const Checkpointer&) = delete;
  Checkpointer& operator=(const Checkpointer&) = delete;

  // Hands `state` to the writer by swapping it into the waiting slot: a state still waiting is
  // replaced (and comes back in `state`, for its memory). Never waits for a write.
  void submit(WorldState& state);
  // submit() and wait until that state is written (the clean shutdown path).
  Result<void> flush(WorldState& state);

  CheckpointStats stats() const;
  const std::string& path() const { return path_; }

 private:
  Checkpointer(std::string path, std::string world, sqlite3* db);
  void loop();
  Result<void> write(const WorldState& state);

  std::string path_, world_;
  sqlite3* db_ = nullptr;
  struct Statements;
  std::unique_ptr<Statements> stmts_;

  mutable std::mutex mutex_;
  std::condition_variable wake_, done_;
  WorldState pending_, writing_;
  bool has_pending_ = false, stop_ = false;
  std::uint64_t submitted_ = 0, finished_ = 0;  // submissions; those written or replaced
  std::optional<Error> last_error_;             // of the last finished write
  std::atomic<std::uint64_t> checkpoints_{0}, failures_{0};
  std::atomic<double> last_ms_{0};
  std::uint64_t failures_since_log_ = 0;
  std::int64_t next_failure_log_ms_ = 0;
  std::thread thread_;
};

}  // namespace vw::server
