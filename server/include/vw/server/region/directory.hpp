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
#include <optional>
#include <string>
#include <vector>

#include "vw/geometry/types.hpp"
#include "vw/server/region/bus.hpp"

namespace vw::server::region {

inline constexpr const char* kDirectoryBucket = "vw_directory";

struct DirectoryRecord {
  std::string region;
  std::string owner;    // instance id of the server holding it; empty: released
  std::string address;  // HOST:PORT clients connect to
  double load = 0;      // e.g. clients + owned bodies / 100, for operators and placement
  std::uint64_t beat = 0;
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
  Directory(Bus& bus, std::string instance_id, double lapse_seconds = 3.0);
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

  const std::string& instance() const { return instance_; }
  const std::optional<std::string>& held() const { return held_; }  // the region served, if any

 private:
  Result<bool> take(const DirectoryEntry& seen, const std::string& address, double load);
  DirectoryEntry view(const std::string& key, const KvEntry& e, std::int64_t now_ns) const;

  Bus& bus_;
  std::string instance_;
  double lapse_;
  std::optional<std::string> held_;
  DirectoryRecord mine_;
  std::uint64_t revision_ = 0;
};

}  // namespace vw::server::region
