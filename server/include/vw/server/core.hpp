#pragma once
// The server's tick-side logic, pure (no sockets, no clocks, no threads): one net::ServerSlot per
// client (handshake, keys, limits, the UDP stream) passes it validated messages; it keeps the
// world logic: avatars, authority over inputs and commands, World::step, catalogue, meshes and
// per-client snapshots (sent through the slot). The network layer
// feeds it NetEvents and carries out what it writes to the Transport; the tick pump calls
// handle() for each event, then tick() once per fixed step, passing the time in.

#include <array>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <unordered_map>
#include <vector>

#include "vw/net/connection.hpp"
#include "vw/net/datagram.hpp"
#include "vw/net/frames.hpp"
#include "vw/net/slot.hpp"
#include "vw/net/snapshot.hpp"
#include "vw/net/token.hpp"
#include "vw/server/authority.hpp"
#include "vw/server/config.hpp"
#include "vw/server/events.hpp"
#include "vw/server/interest.hpp"
#include "vw/server/workers.hpp"
#include "vw/world/scenes.hpp"
#include "vw/world/world.hpp"

namespace vw::server {

// The slots' counters (frames, datagrams, refusals by code, tokens, challenges...) and the world's.
struct CoreCounters : net::SlotCounters {
  std::uint64_t steps = 0;
  std::uint64_t datagrams_unknown_client = 0;  // no session with that client id
  std::uint64_t datagrams_unroutable = 0;      // not even a header
  std::uint64_t corrections = 0;
  std::uint64_t commands_rejected = 0;
  std::uint64_t joined = 0;
  std::uint64_t left = 0;  // Bye or the peer closed
  std::uint64_t snapshot_parts = 0;
  std::uint64_t snapshot_bytes = 0;
  std::uint64_t snapshots_failed = 0;
  std::uint64_t bodies_sent = 0;             // pose records in snapshots, all clients
  std::uint64_t last_tick_bodies_sent = 0;   // the same, in the last tick that sent
  std::uint64_t last_tick_clients_sent = 0;  // clients sent to in that tick
};

// Milliseconds spent in each phase of the last tick() (handle() time is the pump's "events").
struct TickPhases {
  double inputs = 0, commands = 0, step = 0, snapshots = 0, housekeeping = 0, total = 0;
  double interest = 0;   // interest management, a part of `snapshots`
  double commit = 0;     // the scene commit after avatars came or went, a part of `inputs`
  double catalogue = 0;  // catalogues to newcomers and changes to everyone, a part of `snapshots`
};
using CoreClock = double (*)();  // seconds, monotonic; only for TickPhases (may be null)

struct CoreOptions {
  ServerConfig config;
  std::uint16_t udp_port = 0;  // the bound port, for Welcome (0: TCP-only)
  AuthorityLimits limits;
  std::size_t snapshot_bytes_per_tick = 16 * 1024;  // per client, all parts together
  std::size_t max_commands_per_tick = 8;            // per client; a flood is caught before
  std::size_t mesh_backlog = 4u << 20;  // meshes wait while more than this is queued to a client
  // Interest management; built from `config` by default (interest_from()).
  std::optional<InterestConfig> interest;
  // Every slot's rates, bounds and timeouts; built from `config` by default (client_budget()).
  std::optional<net::ClientBudget> budget;
  CoreClock clock = nullptr;
  // Per-client interest and encoding run on these threads (null: on the tick's thread alone).
  WorkerPool* workers = nullptr;
  // Closed server: only connect tokens sealed with this key, for one of `server_names`
  // ("HOST:PORT"), get in. Without a key the server is open (X25519 key agreement).
  std::optional<net::AuthKey> auth_key;
  std::vector<std::string> server_names;
  std::uint64_t (*wall_clock)() = nullptr;  // Unix seconds, for token expiry
};

class ServerCore {
 public:
  // Adds the avatar meshes to `world` and indexes its meshes (the world must stay alive).
  static Result<std::unique_ptr<ServerCore>> create(World& world, scenes::SceneInfo scene,
                                                    const CoreOptions& options,
                                                    Transport& transport);
  ~ServerCore();
  ServerCore(const ServerCore&) = delete;
  ServerCore& operator=(const ServerCore&) = delete;

  // One event from the network, at `now` (seconds since the server started).
  void handle(NetEvent&& event, double now);
  // One fixed step: validated inputs, commands, World::step, then (when `send` is set, the last
  // step of a catch-up run) snapshots to every client; then timeouts.
  void tick(double now, bool send = true);
  // Bye to everyone, and close.
  void shutdown(std::string_view reason);

  std::size_t client_count() const;  // welcomed sessions
  // The reliable bytes one client can need queued at once (catalogue and meshes): the network
  // cuts a reader that falls further behind.
  std::size_t reliable_queue_bound() const;
  std::size_t session_count() const;  // including those still before Hello
  const CoreCounters& counters() const { return counters_; }
  const TickPhases& phases() const { return phases_; }
  World& world() { return world_; }
  float dt() const;
  // The pump's time dilation factor (dilation.hpp), told to clients in every snapshot.
  void set_time_dilation(double factor) { time_dilation_ = factor; }
  double time_dilation() const { return time_dilation_; }

  // ---- Regions (server/src/region/node.cpp: avatars crossing into a neighbour's box) ----
  struct ClientAvatar {
    std::uint64_t client_id = 0;
    std::string name;
    AvatarPoses poses;        // as accepted this tick
    bool redirected = false;  // a Redirect was sent: the session is closing
  };
  std::vector<ClientAvatar> avatars() const;
  // Sends the client Redirect (docs/PROTOCOL.md, "Redirect") and says Bye `grace` seconds later;
  // false when there is no such client or it was redirected already. `web_address`: the new
  // server's HTTP listener, for web clients (empty: it has none).
  bool redirect(std::uint64_t client_id, std::string_view address, std::string_view token,
                std::string_view reason, double grace, std::string_view web_address = {});
  // A client handed over by another region: the first Hello whose auth_token is `ticket`
  // (before `expires_at`, this core's clock) starts at `poses` instead of a spawn point, and its
  // first inputs may have moved as far from them as the speed limits allow since this call (it
  // walked on while it loaded the world), for up to kArrivalCreditSeconds. Calling it again
  // with the same ticket refreshes the poses. `client_id`: for the log, should it expire unused.
  void expect_arrival(std::string ticket, const AvatarPoses& poses, double expires_at,
                      std::uint64_t client_id = 0);
  static constexpr double kArrivalCreditSeconds = 30.0;

  struct Session;

 private:
  ServerCore(World& world, scenes::SceneInfo scene, const CoreOptions& options,
             Transport& transport);
  Result<void> index_world();

  void on_datagram(const NetEvent& e, double now);
  // What the slot passed on (TCP and UDP alike), then forget(s) if the slot closed.
  void on_message(Session& s, const net::SlotMessage& m, double now);
  void on_hello(Session& s, const proto::Hello& m, double now);
  void on_input(Session& s, const proto::Input& m);
  void on_command(Session& s, const proto::Command& m);
  void on_mesh_request(Session& s, const proto::MeshRequest& m);
  void send_meshes();

  void send(Session& s, std::span<const std::uint8_t> envelope,
            std::size_t max_frame_bytes = net::kMaxFrameBytes);
  void send_udp(Session& s, std::span<const std::uint8_t> envelope);
  // Error to the client, then close and forget it; the avatar leaves the world.
  void drop(Session& s, proto::ErrorCode code, std::string reason);
  // Once its slot closed: the avatar leaves the world, the session is removed after the event.
  void forget(Session& s);
  void remove_closed();

  net::CatalogueEntryInfo entry(ModelId id) const;
  void send_catalogue(Session& s);
  void broadcast_catalogue_changes();
  void apply_inputs();
  void judge_input(Session& s, float dt);
  void apply_commands();
  void send_snapshots(double now);
  void send_snapshots_interest(double now);
  void send_parts(Session& s, std::uint32_t tick,
                  Result<std::vector<std::vector<std::uint8_t>>>& parts);
  float model_radius(MeshId mesh);
  void check_timeouts(double now);

  World& world_;
  scenes::SceneInfo scene_;
  CoreOptions opt_;
  Transport& transport_;
  AvatarMeshes avatar_meshes_;
  double tick_dt_ = 1.0 / 60.0;
  double time_dilation_ = 1.0;

  struct MeshEntry {
    std::uint64_t hash = 0;
    std::vector<std::uint8_t> envelope;  // the Meshes message with this mesh alone
    std::string error;                   // why it cannot be sent (too large), else empty
  };
  std::size_t largest_mesh_frame_ = 0;
  std::vector<MeshEntry> meshes_;  // by MeshId slot
  std::unordered_map<std::uint64_t, std::size_t> mesh_by_hash_;

  std::unordered_map<ConnId, std::unique_ptr<Session>> sessions_;
  std::unordered_map<std::uint64_t, ConnId> by_client_id_;
  std::vector<ConnId> closing_;
  std::vector<ModelId> movable_;  // dynamic and kinematic models, for snapshots
  std::vector<ModelId> catalogue_added_;
  std::vector<std::uint64_t> catalogue_removed_;
  bool world_changed_ = false;  // models added or removed: commit before queries
  std::size_t next_spawn_ = 0;
  struct Arrival {
    AvatarPoses poses;
    double expires_at = 0;
    double issued_at = 0;  // when the poses were taken
    std::uint64_t client_id = 0;
  };
  std::unordered_map<std::string, Arrival> arrivals_;           // by Hello.auth_token (regions)
  std::unordered_map<std::string, std::uint64_t> used_tokens_;  // token id -> expiry (Unix s)
  double tokens_purged_at_ = 0;
  double now_ = 0;
  double event_received_ = 0;  // when the event being handled arrived (pump clock)

  CoreCounters counters_;
  TickPhases phases_;

  InterestConfig interest_;
  net::ClientBudget budget_;
  std::unordered_map<std::uint32_t, float> mesh_radius_;  // by MeshId index
  // Interest management's per-tick scratch.
  std::vector<net::QuantisedPose> prev_codes_;  // by entity: the previous tick's code
  std::vector<std::uint8_t> prev_present_;
  std::vector<InterestEntity> im_entities_;
  std::vector<InterestUnit> im_units_;
  std::vector<std::uint32_t> unit_of_entity_;
  std::vector<Session*> im_active_;  // this tick's clients with an open stream, in map order
  InterestIndex im_index_, im_index_exact_;
};

// The interest-management settings of a server configuration.
InterestConfig interest_from(const ServerConfig& config);

// FNV-1a (64-bit) over the vertex floats' and indices' little-endian bytes: Catalogue.mesh_hash.
std::uint64_t mesh_hash(const Mesh& mesh);

}  // namespace vw::server
