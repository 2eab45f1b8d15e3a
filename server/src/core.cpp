#include "vw/server/core.hpp"

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstring>
#include <deque>
#include <numeric>
#include <unordered_set>

#include <spdlog/spdlog.h>

#include "vw/net/channel.hpp"
#include "vw/net/pose_codec.hpp"
#include "vw/server/log_escape.hpp"

namespace vw::server {

namespace {

constexpr std::size_t kCatalogueChunk = 2048;        // entries per Catalogue frame
constexpr std::size_t kTcpSnapshotPart = 16 * 1024;  // TCP-only clients: bytes per part

constexpr std::uint32_t kAvatarColors[] = {0xe6194bff, 0x3cb44bff, 0xffe119ff, 0x4363d8ff,
                                           0xf58231ff, 0x911eb4ff, 0x46f0f0ff, 0xf032e6ff};

std::uint64_t micros(double seconds) {
  return seconds > 0 ? static_cast<std::uint64_t>(seconds * 1e6) : 0;
}

double clock_or_zero(CoreClock c) {
  return c ? c() : 0.0;
}

// Reasons travel in Error and Correction, whose strings are capped by the protocol.
std::string clip(std::string s) {
  if (s.size() > net::kMaxReasonBytes) s.resize(net::kMaxReasonBytes);
  return s;
}

proto::ModelKind to_proto(ModelKind k) {
  switch (k) {
    case ModelKind::Stationary:
      return proto::ModelKind::Stationary;
    case ModelKind::Dynamic:
      return proto::ModelKind::Dynamic;
    case ModelKind::Kinematic:
      return proto::ModelKind::Kinematic;
  }
  return proto::ModelKind::Dynamic;
}

}  // namespace

std::uint64_t mesh_hash(const Mesh& mesh) {
  std::uint64_t h = 0xcbf29ce484222325ull;
  auto mix_u32 = [&h](std::uint32_t v) {
    for (int i = 0; i < 4; ++i) {
      h ^= (v >> (8 * i)) & 0xffu;
      h *= 0x100000001b3ull;
    }
  };
  mix_u32(static_cast<std::uint32_t>(mesh.vertices.size()));
  for (const Vec3& v : mesh.vertices) {
    mix_u32(std::bit_cast<std::uint32_t>(v.x));
    mix_u32(std::bit_cast<std::uint32_t>(v.y));
    mix_u32(std::bit_cast<std::uint32_t>(v.z));
  }
  for (const Triangle& t : mesh.triangles) {
    for (std::uint32_t i : t) mix_u32(i);
  }
  return h == 0 ? 1 : h;  // 0 reads as "no mesh"
}

namespace {

// A session's slot writes to the transport, as this connection.
struct TransportSink final : net::SlotSink {
  TransportSink(Transport& t, ConnId c) : transport(t), conn(c) {}
  void send_frame(std::vector<std::uint8_t> frame) override {
    transport.send_frame(conn, share(std::move(frame)));
  }
  void send_datagram(const net::Address& to, std::vector<std::uint8_t> datagram) override {
    transport.send_datagram(to, std::move(datagram));
  }
  void close() override { transport.close(conn); }
  Transport& transport;
  ConnId conn;
};

}  // namespace

// One client: its protocol slot (handshake, keys, limits, the UDP stream) and its place in the
// world (avatar, inputs, commands, snapshots, meshes).
struct ServerCore::Session {
  struct PendingCommand {
    std::uint32_t sequence = 0;
    proto::CommandKind kind = proto::CommandKind::Grab;
    Part hand = Part::RightHand;
    ModelId target;
    Vec3 impulse{0.0f}, release_velocity{0.0f};
    // Release: the hand's velocity from the Inputs that came before the command, taken when it
    // arrived. Inputs that arrive after it, before the tick judges it, are the hand moving on
    // (back to rest, say) and must not throw the body it has let go.
    Vec3 hand_velocity{0.0f};
  };

  Session(ConnId c, Transport& transport, const net::ClientBudget& budget,
          net::SlotCounters& counters, double now)
      : conn(c), sink(transport, c), slot(budget, counters, sink, now) {}

  ConnId conn = 0;
  TransportSink sink;
  net::ServerSlot slot;
  bool joined = false;     // in the world: avatar, by_client_id_
  bool forgotten = false;  // the slot closed and forget() ran
  bool needs_catalogue = false;
  bool frames_only = false;  // a WebSocket: TCP only whatever Hello.tcp_only says

  std::optional<net::DisplayInfo> display;  // Hello.display: the view-cone priority uses it
  AvatarIds avatar;
  AvatarPoses accepted;
  std::uint64_t judged_step = 0;  // world tick when the last input was judged
  double judged_at = -1;          // and the core clock then (-1: none yet)
  bool has_input = false;
  AvatarPoses proposed;
  std::array<HandVelocity, 2> hand_velocity;  // left, right: what a Release without one throws
  std::vector<PendingCommand> commands;

  std::unique_ptr<net::SnapshotSender> sender;
  std::unique_ptr<ClientInterest> interest;
  // This tick's choice and encoding, made on a worker, sent from the tick's thread.
  InterestSelection selection;
  Result<std::vector<std::vector<std::uint8_t>>> parts;
  double interest_seconds = 0;
  std::unordered_set<std::uint64_t> meshes_sent;
  std::deque<std::size_t> meshes_pending;  // indices into meshes_, sent as the backlog allows
  std::shared_ptr<const std::atomic<std::size_t>> backlog;
  double redirect_bye_at = -1;  // Redirect sent: Bye at this time (regions)
  // Handed over by a neighbouring region: when its arrival poses were taken (core clock), until
  // its head is first accepted; -1 otherwise (judge_input).
  double arrived_from = -1;
};

ServerCore::ServerCore(World& world, scenes::SceneInfo scene, const CoreOptions& options,
                       Transport& transport)
    : world_(world),
      scene_(std::move(scene)),
      opt_(options),
      transport_(transport),
      tick_dt_(1.0 / std::clamp(options.config.tick_rate, 1, 1000)),
      interest_(options.interest ? *options.interest : interest_from(options.config)),
      budget_(options.budget ? *options.budget : client_budget(options.config)) {}

InterestConfig interest_from(const ServerConfig& config) {
  InterestConfig ic;
  ic.enabled = config.interest;
  ic.budget_kbps = config.bandwidth_kbps;
  ic.floor_hz = config.floor_hz;
  ic.cull_bodies = config.cull_bodies;
  ic.visibility_margin = config.visibility_margin;
  return ic;
}

ServerCore::~ServerCore() = default;

Result<std::unique_ptr<ServerCore>> ServerCore::create(World& world, scenes::SceneInfo scene,
                                                       const CoreOptions& options,
                                                       Transport& transport) {
  std::unique_ptr<ServerCore> core(new ServerCore(world, std::move(scene), options, transport));
  auto meshes = add_avatar_meshes(world);
  if (!meshes) return std::unexpected(meshes.error());
  core->avatar_meshes_ = *meshes;
  if (!core->opt_.limits.walkable) {
    core->opt_.limits.walkable = walkable_volume(world, core->scene_);  // the room, a ceiling
  }
  if (auto r = core->index_world(); !r) return std::unexpected(r.error());
  return core;
}

Result<void> ServerCore::index_world() {
  meshes_.resize(world_.mesh_count());
  for (std::uint32_t slot = 0; slot < world_.mesh_count(); ++slot) {
    const Mesh* mesh = world_.mesh(MeshId{slot + 1});
    if (!mesh) continue;
    MeshEntry& e = meshes_[slot];
    e.hash = mesh_hash(*mesh);
    std::vector<float> vertices;
    vertices.reserve(mesh->vertices.size() * 3);
    for (const Vec3& v : mesh->vertices) vertices.insert(vertices.end(), {v.x, v.y, v.z});
    std::vector<std::uint32_t> indices;
    indices.reserve(mesh->triangles.size() * 3);
    for (const Triangle& t : mesh->triangles) indices.insert(indices.end(), t.begin(), t.end());
    const net::MeshDataInfo info{e.hash, vertices, indices};
    auto envelope = net::build_meshes({&info, 1});
    if (envelope.size() + net::kFrameTagBytes <= net::kMaxMeshesFrameBytes) {
      largest_mesh_frame_ = std::max(
          largest_mesh_frame_, envelope.size() + net::kFrameHeaderBytes + net::kFrameTagBytes);
      e.envelope = std::move(envelope);
    } else {
      e.error =
          "mesh '" + std::string(world_.mesh_name(MeshId{slot + 1})) + "' is too large to send";
      spdlog::warn("{}", e.error);
    }
    mesh_by_hash_.emplace(e.hash, slot);
  }
  for (ModelId id : world_.models()) {
    if (world_.info(id)->kind != ModelKind::Stationary) movable_.push_back(id);
  }
  world_.commit();
  return {};
}

float ServerCore::dt() const {
  return static_cast<float>(tick_dt_);
}

std::size_t ServerCore::client_count() const {
  return by_client_id_.size();
}

std::size_t ServerCore::reliable_queue_bound() const {
  // The catalogue (at most ~160 bytes an entry), the meshes in flight (paced by mesh_backlog, plus
  // the one that crossed it), and a megabyte for everything else (corrections, errors, acks).
  constexpr std::size_t kCatalogueEntryBytes = 160;
  return world_.model_count() * kCatalogueEntryBytes + opt_.mesh_backlog + largest_mesh_frame_ +
         (std::size_t{1} << 20);
}

std::size_t ServerCore::session_count() const {
  return sessions_.size();
}

// ---- Events ---------------------------------------------------------------------------------

void ServerCore::handle(NetEvent&& e, double now) {
  now_ = now;
  event_received_ = e.received_at >= 0 ? std::min(e.received_at, now) : now;
  if (e.kind == NetEvent::Kind::Datagram) {
    on_datagram(e, now);
    remove_closed();
    return;
  }
  if (e.kind == NetEvent::Kind::Connected) {
    auto s = std::make_unique<Session>(e.conn, transport_, budget_, counters_, now);
    s->backlog = std::move(e.backlog);
    s->frames_only = e.frames_only;
    sessions_[e.conn] = std::move(s);
    return;
  }
  auto it = sessions_.find(e.conn);
  if (it == sessions_.end() || it->second->slot.closed()) return;
  Session& s = *it->second;
  switch (e.kind) {
    case NetEvent::Kind::Frame: {
      const net::SlotTime t{now, event_received_, static_cast<std::uint32_t>(world_.tick())};
      on_message(s, s.slot.on_frame(e.bytes, t), now);
      break;
    }
    case NetEvent::Kind::Violation:
      drop(s, e.code, e.reason);
      break;
    case NetEvent::Kind::Closed:
      s.slot.closed_by_peer(e.reason.empty() ? "connection closed" : e.reason);
      forget(s);
      break;
    default:
      break;
  }
  remove_closed();
}

void ServerCore::on_datagram(const NetEvent& e, double now) {
  ++counters_.datagrams_in;
  auto id = net::peek_client_id(e.bytes);
  if (!id) {
    ++counters_.datagram_faults[std::size_t(id.error().fault)];
    ++counters_.datagrams_unroutable;
    return;
  }
  auto route = by_client_id_.find(*id);
  if (route == by_client_id_.end()) {
    ++counters_.datagrams_unknown_client;
    return;
  }
  Session& s = *sessions_.at(route->second);
  const net::SlotTime t{now, event_received_, static_cast<std::uint32_t>(world_.tick())};
  on_message(s, s.slot.on_datagram(e.bytes, e.from, t), now);
}

void ServerCore::on_message(Session& s, const net::SlotMessage& m, double now) {
  if (m.ack != 0 && s.sender) s.sender->acknowledge(m.ack);
  if (m) {
    switch (m.type) {
      case proto::Message::Hello:
        on_hello(s, *m.envelope->message_as_Hello(), now);
        break;
      case proto::Message::Input:
        on_input(s, *m.envelope->message_as_Input());
        break;
      case proto::Message::Command:
        on_command(s, *m.envelope->message_as_Command());
        break;
      case proto::Message::MeshRequest:
        on_mesh_request(s, *m.envelope->message_as_MeshRequest());
        break;
      default:
        break;  // the slot passes on no other message
    }
  }
  forget(s);
}

void ServerCore::on_hello(Session& s, const proto::Hello& m, double now) {
  if (client_count() >= static_cast<std::size_t>(opt_.config.max_clients)) {
    return drop(s, proto::ErrorCode::ServerFull,
                "the server is full (" + std::to_string(opt_.config.max_clients) + " clients)");
  }
  if (const auto* d = m.display()) {
    s.display = net::DisplayInfo{d->width(),  d->height(),   d->fov_left(), d->fov_right(),
                                 d->fov_up(), d->fov_down(), d->ipd()};
  }
  net::SlotHandshake h;
  h.auth_key = opt_.auth_key ? &*opt_.auth_key : nullptr;
  h.server_names = opt_.server_names;
  h.wall_unix = opt_.wall_clock ? opt_.wall_clock() : 0;
  h.used_tokens = &used_tokens_;
  h.id_taken = [this](std::uint64_t id) { return by_client_id_.contains(id); };
  h.udp = !opt_.config.tcp_only && opt_.udp_port != 0 && !s.frames_only;
  if (!s.slot.accept(m, h)) return;
  transport_.admit(s.conn);

  const std::size_t n = counters_.joined;
  Pose spawn{Quat::identity(), Vec3{0.0f, scenes::kEyeHeight, 0.0f}};
  const auto arrival = m.auth_token() ? arrivals_.find(m.auth_token()->str()) : arrivals_.end();
  if (arrival != arrivals_.end() && arrival->second.expires_at >= now &&
      (!opt_.limits.walkable || opt_.limits.walkable->contains(arrival->second.poses.head.p))) {
    s.accepted = arrival->second.poses;  // handed over by a neighbouring region
    s.arrived_from = arrival->second.issued_at;
    spawn = s.accepted.head;
    arrivals_.erase(arrival);
  } else {
    if (!scene_.spawns.empty()) spawn = scene_.spawns[next_spawn_++ % scene_.spawns.size()].pose;
    s.accepted = spawn_poses(spawn);
  }
  auto avatar = add_avatar(world_, avatar_meshes_, "avatar_" + std::to_string(n + 1), s.accepted,
                           kAvatarColors[n % std::size(kAvatarColors)]);
  if (!avatar) return drop(s, proto::ErrorCode::Internal, avatar.error().message);
  s.avatar = *avatar;
  for (ModelId id : s.avatar.all()) {
    movable_.push_back(id);
    catalogue_added_.push_back(id);
    (void)world_.set_kinematic_target(id, s.accepted[id == s.avatar.head   ? Part::Head
                                                     : id == s.avatar.left ? Part::LeftHand
                                                                           : Part::RightHand]);
  }
  world_changed_ = true;
  s.judged_step = world_.tick();
  s.judged_at = now_;

  net::SenderConfig sc;
  sc.codec = net::default_codec();
  sc.codec.exact = m.exact_poses();
  sc.repeat_baseline = true;  // announced below: Welcome.snapshot_as_of
  s.sender = std::make_unique<net::SnapshotSender>(sc);

  net::WelcomeInfo w;
  w.client_id = s.slot.client_id();
  w.tick_rate = static_cast<std::uint16_t>(opt_.config.tick_rate);
  w.server_tick = static_cast<std::uint32_t>(world_.tick());
  w.server_time_us = micros(now);
  w.udp_port = s.slot.tcp_only() ? 0 : opt_.udp_port;
  w.avatar_head = s.avatar.head.pack();
  w.avatar_left_hand = s.avatar.left.pack();
  w.avatar_right_hand = s.avatar.right.pack();
  w.spawn = spawn;
  w.codec.position_step = sc.codec.position_step;
  w.codec.world_min = sc.codec.world_min;
  w.codec.position_bits = sc.codec.position_bits;
  w.codec.rotation_bits = sc.codec.rotation_bits;
  w.codec.exact_poses = sc.codec.exact;
  w.snapshot_as_of = sc.repeat_baseline;
  send(s, net::build_welcome(w));
  s.slot.activate();
  s.joined = true;
  s.needs_catalogue = true;  // after this tick's joins and leaves, in tick()
  by_client_id_[s.slot.client_id()] = s.conn;
  ++counters_.joined;
  spdlog::info("client {} '{}' joined (conn {}, {}, avatar head {})", s.slot.client_id(),
               log_escape(s.slot.name()), s.conn, s.slot.tcp_only() ? "TCP only" : "UDP snapshots",
               s.avatar.head.pack());
}

void ServerCore::on_input(Session& s, const proto::Input& m) {
  s.has_input = true;
  s.proposed = {net::from_proto(*m.head()), net::from_proto(*m.left_hand()),
                net::from_proto(*m.right_hand())};
  s.hand_velocity[0].add(m.client_time_us(), s.proposed.left.p, now_);
  s.hand_velocity[1].add(m.client_time_us(), s.proposed.right.p, now_);
}

void ServerCore::on_command(Session& s, const proto::Command& m) {
  if (s.commands.size() >= opt_.max_commands_per_tick) {
    ++counters_.commands_rejected;
    send(s, net::build_command_result(
                {m.sequence(), m.kind(), proto::CommandCode::RateLimited, m.target(),
                 "command " + std::to_string(m.sequence()) + ": more than " +
                     std::to_string(opt_.max_commands_per_tick) + " this tick"}));
    return;
  }
  Session::PendingCommand c;
  c.sequence = m.sequence();
  c.kind = m.kind();
  c.hand = m.hand() == proto::Hand::Left ? Part::LeftHand : Part::RightHand;
  c.target = ModelId::unpack(m.target());
  if (m.impulse()) c.impulse = net::from_proto(*m.impulse());
  if (m.release_velocity()) c.release_velocity = net::from_proto(*m.release_velocity());
  if (c.kind == proto::CommandKind::Release) {
    c.hand_velocity = s.hand_velocity[c.hand == Part::LeftHand ? 0 : 1].estimate(
        opt_.limits.max_throw_speed, now_);
  }
  s.commands.push_back(c);
}

void ServerCore::on_mesh_request(Session& s, const proto::MeshRequest& m) {
  std::size_t unknown = 0;
  std::uint64_t first_unknown = 0;
  for (std::uint64_t hash : *m.hashes()) {
    auto it = mesh_by_hash_.find(hash);
    if (it == mesh_by_hash_.end()) {
      if (unknown++ == 0) first_unknown = hash;
      continue;
    }
    // Each mesh goes once per session: what a client can make the server queue is bounded by
    // the world's own meshes.
    if (!s.meshes_sent.insert(hash).second) continue;
    const MeshEntry& e = meshes_[it->second];
    if (e.envelope.empty()) {
      send(s, net::build_error(proto::ErrorCode::TooLarge, clip(e.error), false));
      continue;
    }
    s.meshes_pending.push_back(it->second);
  }
  // One Error per request, however many hashes it names: no amplification.
  if (unknown > 0) {
    send(s, net::build_error(proto::ErrorCode::Rejected,
                             "MeshRequest: " + std::to_string(unknown) +
                                 " hashes name no mesh of this world (first: " +
                                 std::to_string(first_unknown) + ")",
                             false));
  }
}

// Meshes go out as the client reads them (while its backlog is under mesh_backlog), so a large
// world neither floods the send queue nor trips its limit.
void ServerCore::send_meshes() {
  for (auto& [conn, sp] : sessions_) {
    Session& s = *sp;
    if (!s.slot.active()) continue;
    std::size_t queued = s.backlog ? s.backlog->load() : 0;
    while (!s.meshes_pending.empty() && queued < opt_.mesh_backlog) {
      const MeshEntry& e = meshes_[s.meshes_pending.front()];
      s.meshes_pending.pop_front();
      send(s, e.envelope, net::kMaxMeshesFrameBytes);
      queued += e.envelope.size();
    }
  }
}

// ---- Sending and closing ----------------------------------------------------------------------

void ServerCore::send(Session& s, std::span<const std::uint8_t> envelope,
                      std::size_t max_frame_bytes) {
  if (auto r = s.slot.send(envelope, max_frame_bytes); !r) {
    spdlog::error("client {}: cannot frame a message: {}", s.slot.client_id(), r.error().message);
  }
}

void ServerCore::send_udp(Session& s, std::span<const std::uint8_t> envelope) {
  if (auto r = s.slot.send_datagram(envelope, now_); !r) {
    spdlog::error("client {}: cannot seal a datagram: {}", s.slot.client_id(), r.error().message);
  }
}

void ServerCore::drop(Session& s, proto::ErrorCode code, std::string reason) {
  s.slot.refuse(code, std::move(reason));
  forget(s);
}

void ServerCore::forget(Session& s) {
  if (!s.slot.closed() || s.forgotten) return;
  s.forgotten = true;
  const net::SlotClose& why = s.slot.close_reason();
  if (why.code != proto::ErrorCode::None) {
    spdlog::warn("conn {} (client {} '{}') dropped: {} ({})", s.conn, s.slot.client_id(),
                 log_escape(s.slot.name()), log_escape(why.reason, kMaxLoggedReason),
                 proto::EnumNameErrorCode(why.code));
  }
  if (s.joined) {
    remove_avatar(world_, s.avatar);
    for (ModelId id : s.avatar.all()) {
      std::erase(movable_, id);
      std::erase(catalogue_added_, id);
      catalogue_removed_.push_back(id.pack());
    }
    world_changed_ = true;
    by_client_id_.erase(s.slot.client_id());
    if (why.by_peer) {
      ++counters_.left;
      spdlog::info("client {} '{}' left: {}", s.slot.client_id(), log_escape(s.slot.name()),
                   log_escape(why.reason, kMaxLoggedReason));
    }
  }
  closing_.push_back(s.conn);
}

void ServerCore::remove_closed() {
  for (ConnId c : closing_) sessions_.erase(c);
  closing_.clear();
}

void ServerCore::shutdown(std::string_view reason) {
  for (auto& [conn, s] : sessions_) {
    s->slot.bye(reason);
    forget(*s);
  }
  remove_closed();
}

// ---- The tick ---------------------------------------------------------------------------------

net::CatalogueEntryInfo ServerCore::entry(ModelId id) const {
  const auto info = world_.info(id);
  net::CatalogueEntryInfo e;
  e.model_id = id.pack();
  e.entity = id.slot();
  e.name = std::string(info->name);
  e.kind = to_proto(info->kind);
  e.mesh_hash = info->mesh.is_null() ? 0 : meshes_[info->mesh.slot()].hash;
  e.color = info->material.color;
  e.pose = info->pose;
  // Interest management may cull avatars: their catalogue pose would tell where they are.
  const bool avatar = info->mesh == avatar_meshes_.head || info->mesh == avatar_meshes_.hand;
  if (avatar && interest_.enabled && interest_.cull_avatars) {
    e.streamed_only = true;
    e.pose = Pose{};
  }
  return e;
}

void ServerCore::send_catalogue(Session& s) {
  const std::vector<ModelId> ids = world_.models();
  const auto tick = static_cast<std::uint32_t>(world_.tick());
  std::vector<net::CatalogueEntryInfo> chunk;
  for (std::size_t at = 0; at < ids.size() || at == 0; at += kCatalogueChunk) {
    chunk.clear();
    for (std::size_t i = at; i < std::min(ids.size(), at + kCatalogueChunk); ++i) {
      chunk.push_back(entry(ids[i]));
    }
    send(s, net::build_catalogue(tick, chunk));
    if (ids.empty()) break;
  }
}

void ServerCore::broadcast_catalogue_changes() {
  std::vector<net::CatalogueEntryInfo> added;
  for (ModelId id : catalogue_added_) {
    if (world_.valid(id)) added.push_back(entry(id));
  }
  const bool changes = !added.empty() || !catalogue_removed_.empty();
  const auto tick = static_cast<std::uint32_t>(world_.tick());
  std::vector<std::uint8_t> delta;
  if (changes) delta = net::build_catalogue(tick, added, catalogue_removed_);
  for (auto& [conn, s] : sessions_) {
    if (!s->slot.active()) continue;
    if (s->needs_catalogue) {
      send_catalogue(*s);
      s->needs_catalogue = false;
    } else if (changes) {
      send(*s, delta);
      // Catalogue changes (every join and leave, to everyone) come out of the snapshot budget.
      if (s->interest)
        s->interest->charge(delta.size() + net::kFrameHeaderBytes + net::kFrameTagBytes);
    }
  }
  catalogue_added_.clear();
  catalogue_removed_.clear();
}

void ServerCore::apply_inputs() {
  const float dt = static_cast<float>(tick_dt_);
  for (auto& [conn, sp] : sessions_) {
    Session& s = *sp;
    if (!s.slot.active()) continue;
    if (s.has_input) judge_input(s, dt);
    // Towards what is accepted, at most the speed limits' worth per step (step_towards).
    const std::array<std::pair<ModelId, const Pose*>, 3> parts{
        {{s.avatar.head, &s.accepted.head},
         {s.avatar.left, &s.accepted.left},
         {s.avatar.right, &s.accepted.right}}};
    for (std::size_t i = 0; i < parts.size(); ++i) {
      const auto info = world_.info(parts[i].first);
      if (!info) continue;
      const Pose& goal = *parts[i].second;
      if (info->pose.p == goal.p && info->pose.q == goal.q) continue;
      const float speed = i == 0 ? opt_.limits.max_head_speed : opt_.limits.max_hand_speed;
      // A head moves in wall time: under time dilation each step stands for 1 / factor as long.
      const float wall_dt = dt / static_cast<float>(time_dilation_);
      (void)world_.set_kinematic_target(parts[i].first,
                                        step_towards(info->pose, goal, speed * wall_dt));
    }
  }
}

void ServerCore::judge_input(Session& s, float dt) {
  s.has_input = false;
  const std::uint64_t steps = std::max<std::uint64_t>(1, world_.tick() - s.judged_step);
  s.judged_step = world_.tick();
  // A head moves in wall time: under time dilation each step stands for 1 / factor as long, and
  // a late tick that dropped steps (the catch-up limit) stood for longer still, so the time is
  // the core clock's since the last judgement (counting steps alone corrected clients that
  // moved at their real speed while the server was behind).
  float elapsed = static_cast<float>(steps) * dt / static_cast<float>(time_dilation_);
  if (s.judged_at >= 0) elapsed = std::max(elapsed, static_cast<float>(now_ - s.judged_at));
  s.judged_at = now_;
  AuthorityLimits limits = opt_.limits;
  if (s.arrived_from >= 0) {
    // Handed over by a region: the client walked on while it loaded this world, so its head
    // may be as far from the arrival poses as the speed limits allow since they were taken.
    elapsed = std::max(elapsed, static_cast<float>(now_ - s.arrived_from));
    limits.max_elapsed = std::max(limits.max_elapsed, elapsed);
  }
  const InputVerdict v = check_input(world_, s.avatar, s.accepted, s.proposed, elapsed, limits);
  if (s.arrived_from >= 0) {
    if (v.part_ok[0]) {
      s.arrived_from = -1;
    } else if (now_ - s.arrived_from > kArrivalCreditSeconds) {
      s.arrived_from = -1;
      spdlog::warn(
          "client {} '{}': crossing failed: its head was refused since it arrived from another "
          "region {:.0f} s ago ({}); its avatar stays at the arrival poses",
          s.slot.client_id(), log_escape(s.slot.name()), kArrivalCreditSeconds,
          log_escape(v.reason));
    }
  }
  s.accepted = v.accepted;
  if (!v.ok()) {
    ++counters_.corrections;
    spdlog::debug("client {}: input {} corrected: {}", s.slot.client_id(), s.slot.input_sequence(),
                  v.reason);
    net::CorrectionInfo c;
    c.input_sequence = s.slot.input_sequence();
    c.reason = clip(v.reason);
    c.head = s.accepted.head;
    c.left_hand = s.accepted.left;
    c.right_hand = s.accepted.right;
    send(s, net::build_correction(c));
  }
}

void ServerCore::apply_commands() {
  for (auto& [conn, sp] : sessions_) {
    Session& s = *sp;
    if (!s.slot.active()) continue;
    for (const Session::PendingCommand& c : s.commands) {
      CommandVerdict v;
      switch (c.kind) {
        case proto::CommandKind::Grab:
          v = command_grab(world_, s.avatar, c.hand, c.target, opt_.limits, s.accepted[c.hand].p);
          break;
        case proto::CommandKind::Release:
          v = command_release(world_, s.avatar, c.hand, c.release_velocity, opt_.limits,
                              c.hand_velocity);
          break;
        case proto::CommandKind::Push:
          v = command_push(world_, s.avatar, c.hand, c.target, c.impulse, opt_.limits,
                           s.accepted[c.hand].p);
          break;
      }
      if (!v.ok) {
        ++counters_.commands_rejected;
        send(s, net::build_command_result(
                    {c.sequence, c.kind, v.code, c.target.pack(),
                     clip("command " + std::to_string(c.sequence) + ": " + v.reason)}));
      }
    }
    s.commands.clear();
  }
}

void ServerCore::send_parts(Session& s, std::uint32_t tick,
                            Result<std::vector<std::vector<std::uint8_t>>>& parts) {
  if (!parts) {
    ++counters_.snapshots_failed;
    spdlog::error("client {}: snapshot {}: {}", s.slot.client_id(), tick, parts.error().message);
    return;
  }
  const std::size_t sent = s.sender->last_stats().sent;
  counters_.bodies_sent += sent;
  counters_.last_tick_bodies_sent += sent;
  ++counters_.last_tick_clients_sent;
  if (s.slot.tcp_only()) {
    // Sealed frames cannot be dropped once sealed: a reader this far behind skips the tick
    // (deltas are against acknowledged ticks, so nothing is lost but this tick's poses).
    constexpr std::size_t kTcpSnapshotBacklog = std::size_t{256} << 10;
    if (s.backlog && s.backlog->load() > kTcpSnapshotBacklog) return;
    std::vector<std::uint8_t> all;
    for (const auto& p : *parts) {
      if (auto f = s.slot.frame(p)) {
        all.insert(all.end(), f->begin(), f->end());
        ++counters_.snapshot_parts;
        counters_.snapshot_bytes += p.size();
      }
    }
    transport_.send_snapshot(s.conn, share(std::move(all)));
  } else {
    for (const auto& p : *parts) {
      send_udp(s, p);
      ++counters_.snapshot_parts;
      counters_.snapshot_bytes += p.size();
    }
  }
}

float ServerCore::model_radius(MeshId mesh) {
  if (auto it = mesh_radius_.find(mesh.index); it != mesh_radius_.end()) return it->second;
  const Mesh* m = world_.mesh(mesh);
  const float r = m ? origin_radius(*m) : 0.0f;
  mesh_radius_[mesh.index] = r;
  return r;
}

// Interest management (interest.hpp): per client, the relevant entities it does not hold yet,
// by priority, within its byte budget; what it must no longer see, removed.
void ServerCore::send_snapshots_interest(double now) {
  const auto tick = static_cast<std::uint32_t>(world_.tick());
  const double t_start = clock_or_zero(opt_.clock);
  // The tick's entities: every movable model, quantised once per codec.
  std::vector<net::EntityPose> poses;
  poses.reserve(movable_.size());
  std::uint32_t max_entity = 0;
  im_entities_.clear();
  im_units_.clear();
  im_units_.push_back({});  // unit 0: never culled
  for (ModelId id : movable_) {
    auto info = world_.info(id);
    if (!info) continue;
    poses.push_back({id.slot(), info->pose});
    max_entity = std::max(max_entity, id.slot() + 1);
    InterestEntity e;
    e.entity = id.slot();
    e.position = info->pose.p;
    if (interest_.cull_bodies && info->kind == ModelKind::Dynamic) {
      e.unit = static_cast<std::uint32_t>(im_units_.size());
      im_units_.push_back({.center = info->pose.p,
                           .radius = model_radius(info->mesh),
                           .owner = 0,
                           .cullable = true,
                           .key = id.slot() + 1});
    }
    im_entities_.push_back(e);
  }
  // Avatars: one unit per client, around its head, big enough for its hands.
  if (unit_of_entity_.size() < max_entity) unit_of_entity_.resize(max_entity, 0);
  for (auto& [conn, sp] : sessions_) {
    Session& s = *sp;
    if (!s.slot.active() || s.avatar.head.is_null()) continue;
    const auto unit = static_cast<std::uint32_t>(im_units_.size());
    im_units_.push_back({.center = s.accepted.head.p,
                         .radius = opt_.limits.hand_reach + 0.3f,
                         .owner = s.slot.client_id(),
                         .cullable = interest_.cull_avatars,
                         .key = s.avatar.head.slot() + 1});
    for (ModelId part : s.avatar.all()) {
      if (part.slot() < unit_of_entity_.size()) unit_of_entity_[part.slot()] = unit;
    }
  }
  for (InterestEntity& e : im_entities_) {
    if (e.unit == 0) e.unit = unit_of_entity_[e.entity];
    unit_of_entity_[e.entity] = 0;
  }
  std::vector<net::EntityCode> codes, codes_exact;
  bool have_exact = false;
  // Changed since the previous tick, by the default codec of the first client that needs it.
  const net::PoseCodecConfig* codec = nullptr;
  for (auto& [conn, sp] : sessions_) {
    if (sp->sender && !sp->sender->config().codec.exact) {
      codec = &sp->sender->config().codec;
      break;
    }
  }
  if (codec != nullptr) codes = net::quantise_all(*codec, poses);
  if (prev_codes_.size() < max_entity) {
    prev_codes_.resize(max_entity);
    prev_present_.resize(max_entity, 0);
  }
  if (!codes.empty()) {
    for (std::size_t i = 0; i < codes.size(); ++i) {
      const std::uint32_t ent = codes[i].entity;
      im_entities_[i].changed = !prev_present_[ent] || prev_codes_[ent] != codes[i].code;
    }
    for (auto& p : prev_present_) p = 0;
    for (const auto& c : codes) {
      prev_codes_[c.entity] = c.code;
      prev_present_[c.entity] = 1;
    }
  }

  InterestTick t;
  t.tick = tick;
  t.now = now;
  t.dt = tick_dt_;
  t.entities = im_entities_;
  t.units = im_units_;
  t.max_entity = max_entity;
  t.clients = std::max<std::size_t>(1, client_count());
  im_index_.build(im_entities_, im_units_, max_entity, interest_.cell_size, interest_.far_every);
  t.index = &im_index_;
  double im_seconds = clock_or_zero(opt_.clock) - t_start;
  im_active_.clear();
  for (auto& [conn, sp] : sessions_) {
    Session& s = *sp;
    if (!s.slot.active() || !s.slot.stream_open(now)) continue;
    if (s.sender->config().codec.exact && !have_exact) {
      codes_exact = net::quantise_all(s.sender->config().codec, poses);
      have_exact = true;
      // Exact poses are a debug mode: every entity counts as changed (the settle check against
      // what the client holds still skips the still ones).
      for (InterestEntity& e : im_entities_) e.changed = true;
      im_index_exact_.build(im_entities_, im_units_, max_entity, interest_.cell_size,
                            interest_.far_every);
    }
    if (!s.interest) {
      s.interest = std::make_unique<ClientInterest>(interest_, s.slot.client_id());
      if (s.display) {
        s.interest->set_view(s.display->fov_left, s.display->fov_right, s.display->fov_up,
                             s.display->fov_down);
      }
    }
    im_active_.push_back(&s);
  }
  // Each client's choice and encoding touch only its own state and the tick's shared, read-only
  // data: spread over the workers, then sent in session order whatever the thread count.
  InterestTick exact_tick = t;
  exact_tick.codes = codes_exact;
  exact_tick.index = &im_index_exact_;
  t.codes = codes;
  const auto work = [&](std::size_t k) {
    Session& s = *im_active_[k];
    const bool exact = s.sender->config().codec.exact;
    const InterestTick& ct = exact ? exact_tick : t;
    const double t0 = clock_or_zero(opt_.clock);
    s.sender->set_time_dilation(static_cast<float>(time_dilation_));
    s.interest->select(ct, s.accepted.head, *s.sender, world_, opt_.snapshot_bytes_per_tick,
                       s.selection);
    s.interest_seconds = clock_or_zero(opt_.clock) - t0;
    if (s.selection.skip) return;
    net::SnapshotLimits limits;
    limits.max_bytes = s.selection.max_bytes;
    s.parts = s.sender->encode(tick, micros(now), s.selection.send,
                               s.slot.tcp_only() ? kTcpSnapshotPart : net::kMaxDatagramPayload,
                               limits, s.selection.removed);
    if (s.parts) {
      s.interest->sent(ct, *s.sender,
                       s.slot.tcp_only() ? 4 : net::kDatagramHeaderBytes + net::kDatagramTagBytes);
    }
  };
  if (opt_.workers != nullptr) {
    opt_.workers->run(im_active_.size(), work);
  } else {
    for (std::size_t k = 0; k < im_active_.size(); ++k) work(k);
  }
  for (Session* sp : im_active_) {
    im_seconds += sp->interest_seconds;
    if (!sp->selection.skip) send_parts(*sp, tick, sp->parts);
  }
  phases_.interest = im_seconds * 1e3;
}

void ServerCore::send_snapshots(double now) {
  const auto tick = static_cast<std::uint32_t>(world_.tick());
  if (tick == 0) return;
  counters_.last_tick_bodies_sent = counters_.last_tick_clients_sent = 0;
  if (interest_.enabled) return send_snapshots_interest(now);
  std::vector<net::EntityPose> poses;
  poses.reserve(movable_.size());
  for (ModelId id : movable_) {
    if (auto info = world_.info(id)) poses.push_back({id.slot(), info->pose});
  }
  net::SnapshotLimits limits;
  limits.max_bytes = opt_.snapshot_bytes_per_tick;
  // Quantising is the same for every client of one codec: once per tick, not once per client.
  std::vector<net::EntityCode> quantised, quantised_exact;
  bool have_quantised = false, have_exact = false;
  // An entity's delta costs at most this many bytes; under it the budget cannot bind, and the
  // per-client priority sort is skipped.
  constexpr std::size_t kMaxBytesPerEntity = 24;
  const bool budget_binds = poses.size() * kMaxBytesPerEntity > limits.max_bytes;
  std::vector<std::uint32_t> by_distance;
  std::vector<net::EntityCode> ordered;
  for (auto& [conn, sp] : sessions_) {
    Session& s = *sp;
    if (!s.slot.active() || !s.slot.stream_open(now)) continue;
    const bool exact = s.sender->config().codec.exact;
    std::vector<net::EntityCode>& codes = exact ? quantised_exact : quantised;
    bool& have = exact ? have_exact : have_quantised;
    if (!have) {
      codes = net::quantise_all(s.sender->config().codec, poses);
      have = true;
    }
    std::span<const net::EntityCode> view = codes;
    if (budget_binds) {
      // Nearest first: what is over the budget this tick goes out in a later one.
      const Vec3 eye = s.accepted.head.p;
      by_distance.resize(poses.size());
      std::iota(by_distance.begin(), by_distance.end(), 0u);
      std::sort(by_distance.begin(), by_distance.end(), [&](std::uint32_t a, std::uint32_t b) {
        const Vec3 da = poses[a].pose.p - eye, db = poses[b].pose.p - eye;
        return glm::dot(da, da) < glm::dot(db, db);
      });
      ordered.clear();
      for (std::uint32_t i : by_distance) ordered.push_back(codes[i]);
      view = ordered;
    }
    s.sender->set_time_dilation(static_cast<float>(time_dilation_));
    auto parts =
        s.sender->encode(tick, micros(now), view,
                         s.slot.tcp_only() ? kTcpSnapshotPart : net::kMaxDatagramPayload, limits);
    send_parts(s, tick, parts);
  }
}

void ServerCore::check_timeouts(double now) {
  for (auto& [conn, sp] : sessions_) {
    sp->slot.advance(now);
    if (sp->redirect_bye_at >= 0 && now >= sp->redirect_bye_at && !sp->slot.closed()) {
      spdlog::warn("client {} '{}': crossing failed: still here after its Redirect; said Bye",
                   sp->slot.client_id(), log_escape(sp->slot.name()));
      sp->slot.bye("redirected to another region");
    }
    forget(*sp);
  }
  std::erase_if(arrivals_, [now](const auto& kv) {
    if (kv.second.expires_at >= now) return false;
    spdlog::warn(
        "crossing failed: the arrival of client {} from another region expired unused (the "
        "client did not follow its Redirect here in time)",
        kv.second.client_id);
    return true;
  });
  if (opt_.wall_clock && !used_tokens_.empty() && now - tokens_purged_at_ >= 1.0) {
    tokens_purged_at_ = now;
    const std::uint64_t wall = opt_.wall_clock();
    std::erase_if(used_tokens_, [wall](const auto& kv) { return kv.second <= wall; });
  }
}

void ServerCore::tick(double now, bool send) {
  now_ = now;
  const double t0 = clock_or_zero(opt_.clock);
  if (world_changed_) {
    world_.commit();  // avatars came or went: queries need the scene current
    world_changed_ = false;
  }
  const double t_commit = clock_or_zero(opt_.clock);
  apply_inputs();
  const double t1 = clock_or_zero(opt_.clock);
  apply_commands();
  const double t2 = clock_or_zero(opt_.clock);
  world_.step(dt());
  ++counters_.steps;
  const double t3 = clock_or_zero(opt_.clock);
  double t_catalogue = t3;
  if (send) {
    broadcast_catalogue_changes();
    t_catalogue = clock_or_zero(opt_.clock);
    send_meshes();
    send_snapshots(now);
  }
  const double t4 = clock_or_zero(opt_.clock);
  check_timeouts(now);
  remove_closed();
  const double t5 = clock_or_zero(opt_.clock);
  const double interest = send ? phases_.interest : 0.0;
  phases_ = {(t1 - t0) * 1e3, (t2 - t1) * 1e3,       (t3 - t2) * 1e3,
             (t4 - t3) * 1e3, (t5 - t4) * 1e3,       (t5 - t0) * 1e3,
             interest,        (t_commit - t0) * 1e3, (t_catalogue - t3) * 1e3};
}

// ---- Regions ------------------------------------------------------------------------------------

std::vector<ServerCore::ClientAvatar> ServerCore::avatars() const {
  std::vector<ClientAvatar> out;
  out.reserve(by_client_id_.size());
  for (const auto& [id, conn] : by_client_id_) {
    const Session& s = *sessions_.at(conn);
    out.push_back({id, s.slot.name(), s.accepted, s.redirect_bye_at >= 0});
  }
  return out;
}

bool ServerCore::redirect(std::uint64_t client_id, std::string_view address, std::string_view token,
                          std::string_view reason, double grace, std::string_view web_address) {
  const auto route = by_client_id_.find(client_id);
  if (route == by_client_id_.end()) return false;
  Session& s = *sessions_.at(route->second);
  if (s.redirect_bye_at >= 0 || !s.slot.active()) return false;
  send(s, net::build_redirect(address, token, clip(std::string(reason)), web_address));
  s.redirect_bye_at = now_ + grace;
  spdlog::info("client {} '{}': redirected to {} ({})", client_id, log_escape(s.slot.name()),
               log_escape(std::string(address)), log_escape(std::string(reason)));
  return true;
}

void ServerCore::expect_arrival(std::string ticket, const AvatarPoses& poses, double expires_at,
                                std::uint64_t client_id) {
  arrivals_[std::move(ticket)] = {poses, expires_at, now_, client_id};
}

}  // namespace vw::server
