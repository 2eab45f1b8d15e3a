#pragma once
// One region server's part in the map (docs/OPERATIONS.md, "Regions"): the bus, its place in
// the directory, the handoff engine and the border ghosts, applied to the server's World. The
// World holds every model of the world; this region simulates the movable models it owns, holds
// the neighbours' border models as proxies set to their owners' poses every pump, keeps frozen
// (asleep where last seen) the models of other regions far from it, and holds a body offered to
// a neighbour where it waits at the border. Called on the tick thread only, around the steps.

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "vw/net/token.hpp"
#include "vw/server/region/bus.hpp"
#include "vw/server/region/directory.hpp"
#include "vw/server/region/handoff.hpp"
#include "vw/server/region/link.hpp"
#include "vw/server/region/region_map.hpp"
#include "vw/world/world.hpp"

namespace vw::server {
class ServerCore;
}

namespace vw::server::region {

struct RegionNodeConfig {
  std::string map_file;     // --regions
  std::string region;       // --region
  std::string nats_url;     // --nats
  std::string address;      // HOST:PORT of this server's TCP listener, for the directory
  std::string web_address;  // HOST:PORT of its HTTP listener (the page's /ws); empty: none
  double heartbeat = 1.0;   // s between directory heartbeats
  double lapse = 3.0;       // s without a heartbeat before a standby may take a region
  // Avatar crossings: the key this server's tokens are sealed with (--auth-key; none: open, it
  // hands out arrival tickets), how long a ticket is good for, how long a redirected client
  // is still served, and how far past the border a head must be before it is handed over.
  std::optional<net::AuthKey> auth_key;
  double ticket_ttl = 10.0;      // s
  double redirect_grace = 10.0;  // s: a large world loads slowly on a full machine
  float crossing_depth = 0.25f;  // m
};

struct RegionStats {
  std::string region;
  std::size_t owned = 0, ghosts = 0, frozen = 0;
  HandoffCounters handoffs;
  LinkCounters link;
  BusStats bus;
  double bus_latency = 0;                  // s, the last heartbeat's round trip to the directory
  std::uint64_t avatars_redirected = 0;    // clients sent a Redirect to a neighbour
  std::uint64_t tickets_issued = 0;        // arrivals a neighbour asked for and got
  std::uint64_t crossings_refused = 0;     // requests refused here or by the neighbour (logged)
  std::uint64_t crossings_unanswered = 0;  // requests the neighbour left unanswered 2 s (logged)
};

class RegionNode {
 public:
  static Result<std::unique_ptr<RegionNode>> create(const RegionNodeConfig& config, World& world);
  ~RegionNode();

  void before_steps(World& world, double now);  // ghosts and waiting bodies into the World
  void after_steps(World& world, double now);   // handoffs, ghosts out, heartbeat
  // Avatars: asks the neighbour an avatar's head has crossed into for a ticket and redirects
  // the client with it; answers the neighbours' requests (docs/OPERATIONS.md "Regions").
  void cross_avatars(ServerCore& core, double now);
  RegionStats stats() const;
  // GET /directory: the regions and whole worlds in the bucket (directory_json), as of the last
  // heartbeat; empty before the first.
  const std::string& directory() const;

  struct Impl;

 private:
  explicit RegionNode(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

// The region's lines for GET /metrics (Prometheus text, label region="NAME").
std::string render_metrics(const RegionStats& r);

}  // namespace vw::server::region
