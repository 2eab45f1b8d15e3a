#pragma once
// vwserver --standby (docs/OPERATIONS.md, "Regions", "A standby"): watches the directory until a
// region of the map stops heartbeating, claims it by compare-and-set (of two standbys exactly
// one wins) and returns its name; the caller then serves that region as any region server
// does, restored from the region's database. The claim is made under the instance id the
// region server then uses (instance_id), so its own acquire finds the key already its own.

#include <atomic>
#include <string>

#include "vw/geometry/types.hpp"

namespace vw::server::region {

struct StandbyConfig {
  std::string map_file;  // --regions
  std::string region;    // --region: only this one; empty: any region of the map
  std::string nats_url;  // --nats
  std::string address;   // HOST:PORT this server will serve on, for the directory
  double lapse = 3.0;    // s without a heartbeat before a region may be taken
  double poll = 0.2;     // s between looks at the directory
};

// The directory's owner id of a region server: "<region>@<address>/<pid>".
std::string instance_id(const std::string& region, const std::string& address);

// Blocks until a region is claimed (its name), or `stop` is set or the bus fails (an error).
Result<std::string> wait_and_claim(const StandbyConfig& config, const std::atomic<bool>& stop);

}  // namespace vw::server::region
