#pragma once
// The directory of regions, in the bus's JetStream key-value bucket: key "region.<name>" holds
// who serves it (an instance id), where clients reach it, its load and a heartbeat count. The
// owner rewrites its key every heartbeat by compare-and-set on its own last revision; a key not
// rewritten for `lapse` seconds (by the NATS server's write time) is lapsed, and a standby takes
// it by compare-and-set on the revision it read, so of two standbys only one can win, and the
// old owner's next heartbeat fails: it learns it has been replaced (fencing).
//
// Time is handed in (now_ns: the wall clock, ns since the Unix epoch, as the NATS server writes
// it), so lapses are tested without waiting; hosts' clocks must agree within a fraction of
// `lapse` (NTP).

#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "vw/geometry/types.hpp"
#include "vw/server/region/bus.hpp"

namespace vw::server::region {

inline constexpr const char* kDirectoryBucket = "vw_directory";
// Key prefixes: the regions of a map, and whole worlds (vwserver --instance NAME).
inline constexpr const char* kRegionKeys = "region.";
inline constexpr const char* kWorldKeys = "world.";

struct DirectoryRecord {
  std::string region;
  std::string owner;    // instance id of the server holding it; empty: released
  std::string address;  // HOST:PORT clients connect to
  double load = 0;      // e.g. clients + owned bodies / 100, for operators and placement
  std::uint64_t beat = 0;
  std::string web_address;  // HOST:PORT of its HTTP listener (the page's /ws); empty: none
};

struct DirectoryEntry {
  DirectoryRecord record;
  std::uint64_t revision = 0;
  double age = 0;  // s since the last write, by now_ns
  bool lapsed = false;
};

std::string encode_record(const DirectoryRecord& r);
Result<DirectoryRecord> decode_record(const std::string& key, const std::string& value);

class Directory {
 public:
  // `prefix`: kRegionKeys, or kWorldKeys for a whole world listed by name.
  Directory(Bus& bus, std::string instance_id, double lapse_seconds = 3.0,
            std::string prefix = kRegionKeys);
  Result<void> open();  // the bucket, created if absent

  // Starts serving `region`: creates its key, or takes it over when lapsed. An error names the
  // live owner when there is one (start this server with --standby, or stop that one).
  Result<void> acquire(const std::string& region, const std::string& address, double load,
                       std::int64_t now_ns);
  // Standby: takes `region` if its heartbeat has lapsed. True when this instance won it.
  Result<bool> claim_if_lapsed(const std::string& region, const std::string& address,
                               std::int64_t now_ns);
  // The owner's heartbeat. An error when someone else has written the key since (this server
  // has been replaced and must stop serving the region).
  Result<void> heartbeat(double load);

  // A clean stop: the key says nobody serves the region, so that it can be taken at once
  // (compare-and-set too: a region already taken over is left alone).
  Result<void> release();

  Result<std::optional<DirectoryEntry>> lookup(const std::string& region, std::int64_t now_ns);
  Result<std::vector<DirectoryEntry>> list(std::int64_t now_ns);

  // Written into this instance's records from the next acquire or take on.
  void set_web_address(std::string address) { web_address_ = std::move(address); }

  const std::string& instance() const { return instance_; }
  const std::optional<std::string>& held() const { return held_; }  // the region served, if any

 private:
  Result<bool> take(const DirectoryEntry& seen, const std::string& address, double load);
  DirectoryEntry view(const std::string& key, const KvEntry& e, std::int64_t now_ns) const;

  std::string key_of(const std::string& name) const { return prefix_ + name; }

  Bus& bus_;
  std::string instance_;
  double lapse_;
  std::string prefix_;
  std::string web_address_;
  std::optional<std::string> held_;
  DirectoryRecord mine_;
  std::uint64_t revision_ = 0;
};

// GET /directory (docs/OPERATIONS.md "Regions", "Finding a region"): every region and whole
// world in the bucket, as JSON: {"regions": [{"name", "address", "web_address", "load", "owner",
// "age", "serving"}...], "worlds": [...]}; "serving" is false for a lapsed or released one,
// "web_address" "" for a server without an HTTP listener. `self`, when not empty, is added as
// "self": the region the answering server serves, so that a page opened at another name of the
// same host (localhost for 127.0.0.1) still knows which entry is its own.
Result<std::string> directory_json(Bus& bus, double lapse_seconds, std::int64_t now_ns,
                                   const std::string& self = {});

// A whole-world vwserver (no --regions) listed in the directory under a name (--instance), so
// that a fleet of small worlds can be found by name. Called on the tick thread only.
class WorldListing {
 public:
  static Result<std::unique_ptr<WorldListing>> create(const std::string& nats_url,
                                                      const std::string& name,
                                                      const std::string& address,
                                                      double heartbeat = 1.0, double lapse = 3.0);
  ~WorldListing();
  // Each pump: the heartbeat when due (and the directory's JSON refreshed with it).
  void beat(double load, double now);
  const std::string& directory() const { return json_; }

 private:
  WorldListing() = default;
  std::unique_ptr<Bus> bus_;
  std::unique_ptr<Directory> directory_;
  std::string name_;
  double heartbeat_ = 1.0, lapse_ = 3.0, next_ = 0;
  std::string json_;
};

}  // namespace vw::server::region
