#include "vw/server/region/directory.hpp"

#include <unistd.h>
#include <chrono>

#include <spdlog/spdlog.h>
#include <nlohmann/json.hpp>

namespace vw::server::region {

std::string encode_record(const DirectoryRecord& r) {
  nlohmann::json j{{"region", r.region},
                   {"owner", r.owner},
                   {"address", r.address},
                   {"load", r.load},
                   {"beat", r.beat}};
  if (!r.web_address.empty()) j["web_address"] = r.web_address;
  return j.dump();
}

Result<DirectoryRecord> decode_record(const std::string& key, const std::string& value) {
  try {
    const auto j = nlohmann::json::parse(value);
    DirectoryRecord r;
    r.region = j.at("region").get<std::string>();
    r.owner = j.at("owner").get<std::string>();
    r.address = j.at("address").get<std::string>();
    r.load = j.at("load").get<double>();
    r.beat = j.at("beat").get<std::uint64_t>();
    r.web_address = j.value("web_address", std::string());
    return r;
  } catch (const nlohmann::json::exception& e) {
    return fail("directory: key " + key + ": not a region record: " + e.what());
  }
}

Directory::Directory(Bus& bus, std::string instance_id, double lapse_seconds, std::string prefix)
    : bus_(bus),
      instance_(std::move(instance_id)),
      lapse_(lapse_seconds),
      prefix_(std::move(prefix)) {}

Result<void> Directory::open() {
  return bus_.open_bucket(kDirectoryBucket);
}

DirectoryEntry Directory::view(const std::string& key, const KvEntry& e,
                               std::int64_t now_ns) const {
  DirectoryEntry out;
  auto r = decode_record(key, e.value);
  if (r) out.record = std::move(*r);
  out.revision = e.revision;
  out.age = static_cast<double>(now_ns - e.written_ns) * 1e-9;
  // An unreadable or released record serves no one: it is as good as lapsed.
  out.lapsed = !r || out.record.owner.empty() || out.age > lapse_;
  return out;
}

Result<std::optional<DirectoryEntry>> Directory::lookup(const std::string& region,
                                                        std::int64_t now_ns) {
  auto e = bus_.kv_get(key_of(region));
  if (!e) return std::unexpected(e.error());
  if (!*e) return std::optional<DirectoryEntry>{};
  return std::optional<DirectoryEntry>{view(key_of(region), **e, now_ns)};
}

Result<std::vector<DirectoryEntry>> Directory::list(std::int64_t now_ns) {
  auto keys = bus_.kv_keys();
  if (!keys) return std::unexpected(keys.error());
  std::vector<DirectoryEntry> out;
  for (const std::string& k : *keys) {
    if (k.rfind(prefix_, 0) != 0) continue;
    auto e = bus_.kv_get(k);
    if (!e) return std::unexpected(e.error());
    if (*e) out.push_back(view(k, **e, now_ns));
  }
  return out;
}

Result<bool> Directory::take(const DirectoryEntry& seen, const std::string& address, double load) {
  DirectoryRecord next{seen.record.region,   instance_,   address, load,
                       seen.record.beat + 1, web_address_};
  auto rev = bus_.kv_update(key_of(next.region), encode_record(next), seen.revision);
  if (!rev) return std::unexpected(rev.error());
  if (!*rev) return false;  // another instance wrote first
  held_ = next.region;
  mine_ = std::move(next);
  revision_ = **rev;
  return true;
}

Result<void> Directory::acquire(const std::string& region, const std::string& address, double load,
                                std::int64_t now_ns) {
  DirectoryRecord first{region, instance_, address, load, 1, web_address_};
  auto rev = bus_.kv_create(key_of(region), encode_record(first));
  if (!rev) return std::unexpected(rev.error());
  if (*rev) {
    held_ = region;
    mine_ = std::move(first);
    revision_ = **rev;
    return {};
  }
  auto seen = lookup(region, now_ns);
  if (!seen) return std::unexpected(seen.error());
  if (*seen && !(*seen)->lapsed && (*seen)->record.owner != instance_) {
    return fail("region " + region + " is already served by " + (*seen)->record.owner + " at " +
                (*seen)->record.address + " (heartbeat " + std::to_string((*seen)->age) +
                " s ago): stop that server, or start this one with --standby");
  }
  if (!*seen) return acquire(region, address, load, now_ns);  // deleted meanwhile
  (*seen)->record.region = region;
  auto won = take(**seen, address, load);
  if (!won) return std::unexpected(won.error());
  if (!*won) return fail("region " + region + ": another server took it at the same moment");
  spdlog::info("directory: took over region {} (its last heartbeat was {:.1f} s ago)", region,
               (*seen)->age);
  return {};
}

Result<bool> Directory::claim_if_lapsed(const std::string& region, const std::string& address,
                                        std::int64_t now_ns) {
  auto seen = lookup(region, now_ns);
  if (!seen) return std::unexpected(seen.error());
  if (!*seen || !(*seen)->lapsed) return false;
  (*seen)->record.region = region;
  return take(**seen, address, (*seen)->record.load);
}

Result<void> Directory::heartbeat(double load) {
  if (!held_) return fail("directory: heartbeat without a region (acquire one first)");
  DirectoryRecord next = mine_;
  next.load = load;
  ++next.beat;
  auto rev = bus_.kv_update(key_of(*held_), encode_record(next), revision_);
  if (!rev) return std::unexpected(rev.error());
  if (!*rev) {
    const std::string lost = *held_;
    held_.reset();
    return fail("directory: region " + lost +
                " was taken over by another server (this one's heartbeat lapsed): stop serving it");
  }
  mine_ = std::move(next);
  revision_ = **rev;
  return {};
}

Result<void> Directory::release() {
  if (!held_) return {};
  DirectoryRecord free{*held_, "", "", 0, mine_.beat + 1, ""};
  const std::string region = *held_;
  held_.reset();
  auto rev = bus_.kv_update(key_of(region), encode_record(free), revision_);
  if (!rev) return std::unexpected(rev.error());
  return {};
}

Result<std::string> directory_json(Bus& bus, double lapse_seconds, std::int64_t now_ns,
                                   const std::string& self) {
  nlohmann::json out{{"regions", nlohmann::json::array()}, {"worlds", nlohmann::json::array()}};
  if (!self.empty()) out["self"] = self;
  for (const auto& [prefix, field] : {std::pair{kRegionKeys, "regions"}, {kWorldKeys, "worlds"}}) {
    Directory view(bus, "", lapse_seconds, prefix);
    auto entries = view.list(now_ns);
    if (!entries) return std::unexpected(entries.error());
    for (const DirectoryEntry& e : *entries) {
      out[field].push_back({{"name", e.record.region},
                            {"address", e.record.address},
                            {"web_address", e.record.web_address},
                            {"load", e.record.load},
                            {"owner", e.record.owner},
                            {"age", e.age},
                            {"serving", !e.lapsed}});
    }
  }
  return out.dump() + "\n";
}

namespace {

std::int64_t wall_ns() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(
             std::chrono::system_clock::now().time_since_epoch())
      .count();
}

}  // namespace

Result<std::unique_ptr<WorldListing>> WorldListing::create(const std::string& nats_url,
                                                           const std::string& name,
                                                           const std::string& address,
                                                           double heartbeat, double lapse) {
  std::unique_ptr<WorldListing> w(new WorldListing());
  BusOptions bo;
  bo.url = nats_url;
  bo.name = "vwserver world " + name;
  auto bus = Bus::connect(bo);
  if (!bus) return std::unexpected(bus.error());
  w->bus_ = std::move(*bus);
  w->name_ = name;
  w->heartbeat_ = heartbeat;
  w->lapse_ = lapse;
  w->directory_ = std::make_unique<Directory>(
      *w->bus_, name + "@" + address + "/" + std::to_string(::getpid()), lapse, kWorldKeys);
  if (auto r = w->directory_->open(); !r) return std::unexpected(r.error());
  if (auto r = w->directory_->acquire(name, address, 0, wall_ns()); !r) {
    return fail("--instance " + name + ": " + r.error().message);
  }
  spdlog::info("directory: this world is listed as '{}' at {} (bus {})", name, address,
               redacted_url(nats_url));
  return w;
}

WorldListing::~WorldListing() {
  if (directory_) (void)directory_->release();
}

void WorldListing::beat(double load, double now) {
  if (now < next_) return;
  next_ = now + heartbeat_;
  if (auto r = directory_->heartbeat(load); !r) {
    spdlog::error("directory: world '{}': {}", name_, r.error().message);
  }
  if (auto j = directory_json(*bus_, lapse_, wall_ns())) json_ = std::move(*j);
}

}  // namespace vw::server::region
