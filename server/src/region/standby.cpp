#include "vw/server/region/standby.hpp"

#include <unistd.h>
#include <chrono>
#include <memory>
#include <thread>
#include <vector>

#include <spdlog/spdlog.h>

#include "vw/server/region/bus.hpp"
#include "vw/server/region/directory.hpp"
#include "vw/server/region/region_map.hpp"

namespace vw::server::region {

std::string instance_id(const std::string& region, const std::string& address) {
  return region + "@" + address + "/" + std::to_string(::getpid());
}

Result<std::string> wait_and_claim(const StandbyConfig& config, const std::atomic<bool>& stop) {
  auto map = read_region_map(config.map_file);
  if (!map) return std::unexpected(map.error());
  std::vector<std::string> watched;
  for (const RegionBox& r : map->regions) {
    if (config.region.empty() || r.name == config.region) watched.push_back(r.name);
  }
  if (watched.empty()) {
    if (auto r = map->find(config.region); !r) return std::unexpected(r.error());
  }
  BusOptions bo;
  bo.url = config.nats_url;
  bo.name = "vwserver standby";
  auto bus = Bus::connect(bo);
  if (!bus) return std::unexpected(bus.error());
  // One directory view per region: each claims under the id its region server will use.
  std::vector<std::unique_ptr<Directory>> dirs;
  for (const std::string& name : watched) {
    dirs.push_back(
        std::make_unique<Directory>(**bus, instance_id(name, config.address), config.lapse));
  }
  if (auto r = dirs.front()->open(); !r) return std::unexpected(r.error());
  std::string names;
  for (const std::string& n : watched) names += (names.empty() ? "" : ", ") + n;
  spdlog::info("standby: watching regions {} of {} (taken when a heartbeat is {} s old)", names,
               config.map_file, config.lapse);
  while (!stop.load()) {
    const auto now_ns = std::chrono::duration_cast<std::chrono::nanoseconds>(
                            std::chrono::system_clock::now().time_since_epoch())
                            .count();
    for (std::size_t i = 0; i < watched.size(); ++i) {
      auto seen = dirs[i]->lookup(watched[i], now_ns);
      if (!seen) {
        spdlog::warn("standby: directory: {}", seen.error().message);
        continue;
      }
      // A region never started is not ours to take: it has no database to restore from.
      if (!*seen || !(*seen)->lapsed) continue;
      auto won = dirs[i]->claim_if_lapsed(watched[i], config.address, now_ns);
      if (!won) {
        spdlog::warn("standby: claiming region {}: {}", watched[i], won.error().message);
        continue;
      }
      if (*won) {
        spdlog::info("standby: region {} lapsed (last heartbeat {:.1f} s ago, {}): claimed it",
                     watched[i], (*seen)->age,
                     (*seen)->record.owner.empty() ? "released" : (*seen)->record.owner);
        return watched[i];
      }
      spdlog::info("standby: region {}: another server claimed it first", watched[i]);
    }
    std::this_thread::sleep_for(std::chrono::duration<double>(config.poll));
  }
  return fail("standby: stopped before any region lapsed");
}

}  // namespace vw::server::region
