#include "vw/client/session.hpp"

#include "vw/net/token.hpp"

#include <algorithm>
#include <cinttypes>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>

namespace vw::client {

// ---- MeshCache --------------------------------------------------------------------------------

MeshCache::MeshCache(std::string dir) : dir_(std::move(dir)) {
  if (!dir_.empty()) {
    std::error_code ec;
    std::filesystem::create_directories(dir_, ec);
  }
}

namespace {

std::string mesh_path(const std::string& dir, std::uint64_t hash) {
  char name[32];
  std::snprintf(name, sizeof name, "%016" PRIx64 ".vwmesh", hash);
  return dir + "/" + name;
}

std::shared_ptr<const Mesh> read_mesh_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return nullptr;
  std::uint32_t nv = 0, nt = 0;
  in.read(reinterpret_cast<char*>(&nv), 4);
  in.read(reinterpret_cast<char*>(&nt), 4);
  if (!in || nv > (1u << 24) || nt > (1u << 24)) return nullptr;
  auto m = std::make_shared<Mesh>();
  m->vertices.resize(nv);
  m->triangles.resize(nt);
  in.read(reinterpret_cast<char*>(m->vertices.data()), std::streamsize(nv) * 12);
  in.read(reinterpret_cast<char*>(m->triangles.data()), std::streamsize(nt) * 12);
  if (!in || !validate_mesh(*m)) return nullptr;
  return m;
}

void write_mesh_file(const std::string& path, const Mesh& m) {
  const std::string tmp = path + ".tmp";
  {
    std::ofstream out(tmp, std::ios::binary);
    if (!out) return;
    const auto nv = static_cast<std::uint32_t>(m.vertices.size());
    const auto nt = static_cast<std::uint32_t>(m.triangles.size());
    out.write(reinterpret_cast<const char*>(&nv), 4);
    out.write(reinterpret_cast<const char*>(&nt), 4);
    out.write(reinterpret_cast<const char*>(m.vertices.data()), std::streamsize(nv) * 12);
    out.write(reinterpret_cast<const char*>(m.triangles.data()), std::streamsize(nt) * 12);
    if (!out) return;
  }
  std::error_code ec;
  std::filesystem::rename(tmp, path, ec);
}

static_assert(sizeof(Vec3) == 12 && sizeof(Triangle) == 12);

}  // namespace

std::shared_ptr<const Mesh> MeshCache::find(std::uint64_t hash) {
  std::lock_guard lock(mutex_);
  if (auto it = meshes_.find(hash); it != meshes_.end()) return it->second;
  if (dir_.empty()) return nullptr;
  auto m = read_mesh_file(mesh_path(dir_, hash));
  if (m) meshes_[hash] = m;
  return m;
}

void MeshCache::insert(std::uint64_t hash, std::shared_ptr<const Mesh> mesh) {
  std::lock_guard lock(mutex_);
  if (!dir_.empty()) write_mesh_file(mesh_path(dir_, hash), *mesh);
  meshes_[hash] = std::move(mesh);
}

std::size_t MeshCache::size() const {
  std::lock_guard lock(mutex_);
  return meshes_.size();
}

// ---- names ------------------------------------------------------------------------------------

const char* state_name(SessionState s) {
  switch (s) {
    case SessionState::Connecting:
      return "connecting";
    case SessionState::AwaitWelcome:
      return "awaiting welcome";
    case SessionState::Loading:
      return "loading";
    case SessionState::Streaming:
      return "streaming";
    case SessionState::Closed:
      return "closed";
  }
  return "?";
}

const char* event_name(EventKind k) {
  switch (k) {
    case EventKind::ModelAdded:
      return "model_added";
    case EventKind::ModelRemoved:
      return "model_removed";
    case EventKind::Corrected:
      return "corrected";
    case EventKind::ServerError:
      return "server_error";
    case EventKind::Disconnected:
      return "disconnected";
    case EventKind::ModelHidden:
      return "model_hidden";
    case EventKind::ModelShown:
      return "model_shown";
    case EventKind::Redirected:
      return "redirected";
    case EventKind::CommandRefused:
      return "command_refused";
  }
  return "?";
}

DisplayConfig ClientOptions::default_display() {
  DisplayConfig d;
  d.fov_y = kPi / 2;
  return d;
}

// ---- AgeHistogram -----------------------------------------------------------------------------

void AgeHistogram::add(double ms) {
  if (!std::isfinite(ms)) return;
  ms = std::max(0.0, ms);
  std::size_t i;
  if (ms < 50.0) {
    i = static_cast<std::size_t>(ms / 0.05);
  } else if (ms < 1050.0) {
    i = kFine + static_cast<std::size_t>(ms - 50.0);
  } else if (ms < 1050.0 + 100.0 * kSeconds) {
    i = kFine + kCoarse + static_cast<std::size_t>((ms - 1050.0) / 100.0);
  } else {
    i = kFine + kCoarse + kSeconds;
  }
  ++buckets_[std::min(i, buckets_.size() - 1)];
  ++count_;
  max_ = std::max(max_, ms);
}

void AgeHistogram::merge(const AgeHistogram& o) {
  for (std::size_t i = 0; i < buckets_.size(); ++i) buckets_[i] += o.buckets_[i];
  count_ += o.count_;
  max_ = std::max(max_, o.max_);
}

double AgeHistogram::percentile(double p) const {
  if (count_ == 0) return 0;
  const auto rank = static_cast<std::uint64_t>(
      std::ceil(std::clamp(p, 0.0, 100.0) / 100.0 * static_cast<double>(count_)));
  std::uint64_t seen = 0;
  for (std::size_t i = 0; i < buckets_.size(); ++i) {
    seen += buckets_[i];
    if (seen >= std::max<std::uint64_t>(rank, 1)) {
      // The bucket's upper edge: a conservative figure.
      if (i < kFine) return static_cast<double>(i + 1) * 0.05;
      if (i < kFine + kCoarse) return 50.0 + static_cast<double>(i - kFine + 1);
      if (i < kFine + kCoarse + kSeconds) {
        return std::min(max_, 1050.0 + 100.0 * static_cast<double>(i - kFine - kCoarse + 1));
      }
      return max_;
    }
  }
  return max_;
}

// ---- ClientSession ----------------------------------------------------------------------------

namespace {

// Element i of a vector of 64-bit values, read bytewise: the FlatBuffers Verifier checks only
// 4-byte alignment there, so a hostile peer can put the elements at 4 mod 8 (found fuzzing).
std::uint64_t u64_at(const flatbuffers::Vector<std::uint64_t>& v, flatbuffers::uoffset_t i) {
  std::uint64_t x = 0;
  std::memcpy(&x, v.Data() + std::size_t{8} * i, sizeof x);
  return flatbuffers::EndianScalar(x);
}

Rgba8 colour_of(std::uint32_t rgba) {
  return {static_cast<std::uint8_t>(rgba >> 24), static_cast<std::uint8_t>(rgba >> 16),
          static_cast<std::uint8_t>(rgba >> 8), static_cast<std::uint8_t>(rgba)};
}

net::DisplayInfo display_info(const DisplayConfig& d) {
  net::DisplayInfo out;
  out.width = static_cast<std::uint16_t>(std::clamp(d.width, 1, 65535));
  out.height = static_cast<std::uint16_t>(std::clamp(d.height, 1, 65535));
  if (d.fov_angles) {
    out.fov_left = (*d.fov_angles)[0];
    out.fov_right = (*d.fov_angles)[1];
    out.fov_up = (*d.fov_angles)[2];
    out.fov_down = (*d.fov_angles)[3];
  } else if (d.fov_y) {
    const float half_y = *d.fov_y / 2;
    const float aspect = static_cast<float>(d.width) / static_cast<float>(d.height);
    const float half_x = std::atan(std::tan(half_y) * aspect);
    out.fov_left = -half_x;
    out.fov_right = half_x;
    out.fov_up = half_y;
    out.fov_down = -half_y;
  }
  out.ipd = d.ipd;
  return out;
}

}  // namespace

ClientSession::ClientSession(ClientOptions options, std::shared_ptr<MeshCache> cache)
    : opt_(std::move(options)),
      cache_(cache ? std::move(cache) : std::make_shared<MeshCache>()),
      reader_(net::kMaxMeshesFrameBytes),
      buffer_(opt_.interpolation) {
  opt_.input_rate_hz = std::clamp(opt_.input_rate_hz, 1.0, double(net::kMaxInputHz));
  opt_.ping_rate_hz = std::clamp(opt_.ping_rate_hz, 0.1, double(net::kMaxPingHz));
}

void ClientSession::on_connected(std::int64_t now_us) {
  if (state_ != SessionState::Connecting) return;
  started_us_ = last_received_us_ = now_us;
  net::HelloInfo h;
  h.client_name = opt_.name.substr(0, net::kMaxNameBytes);
  h.display = display_info(opt_.display);
  if (opt_.auth_token.starts_with(net::kArrivalTicketPrefix)) {
    // An open region's arrival ticket: keys by X25519 as always, the ticket places the avatar.
    kx_ = net::KeyExchange::generate();
    h.key_exchange.assign(kx_->public_key().begin(), kx_->public_key().end());
    h.auth_token = opt_.auth_token;
  } else if (!opt_.auth_token.empty()) {
    auto token = net::decode_token(opt_.auth_token);
    if (!token) return finish(proto::ErrorCode::Unauthorised, token.error().message);
    token_keys_ = token->client_keys();
    h.auth_token = net::private_text(*token);
  } else {
    kx_ = net::KeyExchange::generate();
    h.key_exchange.assign(kx_->public_key().begin(), kx_->public_key().end());
  }
  h.tcp_only = opt_.tcp_only;
  h.exact_poses = opt_.exact_poses;
  send_tcp(net::build_hello(h));
  state_ = SessionState::AwaitWelcome;
}

void ClientSession::on_tcp_bytes(std::span<const std::uint8_t> bytes, std::int64_t now_us) {
  if (closed()) return;
  stats_.bytes_down += bytes.size();
  last_received_us_ = now_us;
  if (auto fed = reader_.feed(bytes); !fed) {
    return finish(proto::ErrorCode::Malformed, "bad frame from the server: " + fed.error().message);
  }
  while (auto payload = reader_.pop()) {
    ++stats_.frames_in;
    if (sealed_) {
      // Opened into a vector of its own: aligned for FlatBuffers' in-place reads.
      auto plain = frames_in_.open(*payload);
      if (!plain)
        return finish(proto::ErrorCode::Malformed, "from the server: " + plain.error().message);
      on_envelope(*plain, false, now_us);
    } else if (reinterpret_cast<std::uintptr_t>(payload->data()) % 8 != 0) {
      // FlatBuffers reads scalars in place, and a payload sits at 4 mod 8 after its frame header
      // (anywhere after an odd-length frame): unless 8-aligned it is read from a copy, as its
      // 64-bit fields would be misaligned loads (UB; fuzz/regressions/client_session/).
      on_envelope(std::vector<std::uint8_t>(payload->begin(), payload->end()), false, now_us);
    } else {
      on_envelope(*payload, false, now_us);
    }
    if (closed()) return;
  }
}

void ClientSession::on_datagram(std::span<const std::uint8_t> bytes, std::int64_t now_us) {
  if (closed() || client_id_ == 0 || tcp_only_) return;
  stats_.bytes_down += bytes.size();
  auto opened = net::open(keys_.rx, net::Direction::ServerToClient, bytes, &window_);
  if (!opened || opened->header.client_id != client_id_) {
    ++stats_.datagrams_rejected;
    return;
  }
  ++stats_.datagrams_in;
  last_received_us_ = now_us;
  on_envelope(opened->payload, true, now_us);
}

void ClientSession::on_transport_closed(const std::string& reason, std::int64_t) {
  if (closed()) return;
  finish(proto::ErrorCode::None, reason);
}

void ClientSession::close(const std::string& reason, std::int64_t) {
  if (closed()) return;
  if (state_ != SessionState::Connecting) send_tcp(net::build_bye(reason));
  finish(proto::ErrorCode::None, reason);
}

bool ClientSession::retry_join(std::int64_t now_us) {
  if (!closed() || !join_retry_at_ || now_us < *join_retry_at_) return false;
  const int attempts = join_attempts_ + 1;
  auto source = std::move(source_);
  const auto origin = source_origin_;
  const AvatarPose own = own_;
  auto events = std::move(events_);
  const SessionStats stats = stats_;
  *this = ClientSession(opt_, cache_);
  source_ = std::move(source);
  source_origin_ = origin;
  own_ = own;
  events_ = std::move(events);  // the refusal's Disconnected stays for the caller to see
  stats_ = stats;
  join_attempts_ = attempts;
  return true;
}

void ClientSession::finish(proto::ErrorCode code, const std::string& reason) {
  if (closed()) return;
  state_ = SessionState::Closed;
  close_code_ = code;
  close_reason_ = reason;
  emit({EventKind::Disconnected, 0, code, reason});
}

namespace {

// Appends, dropping the oldest beyond `max`.
template <class T>
void push_bounded(std::deque<T>& q, T v, std::size_t max) {
  if (q.size() >= max) q.pop_front();
  q.push_back(std::move(v));
}

// Everything queued, oldest first; the queue is left empty.
template <class T>
std::vector<T> drain(std::deque<T>& q) {
  std::vector<T> out(std::make_move_iterator(q.begin()), std::make_move_iterator(q.end()));
  q.clear();
  return out;
}

}  // namespace

void ClientSession::emit(Event e) {
  push_bounded(events_, std::move(e), opt_.max_events);
}

std::vector<Event> ClientSession::take_events() {
  return drain(events_);
}

std::vector<std::uint8_t> ClientSession::take_tcp_bytes() {
  std::vector<std::uint8_t> out;
  out.swap(tcp_out_);
  return out;
}

std::vector<std::vector<std::uint8_t>> ClientSession::take_datagrams() {
  std::vector<std::vector<std::uint8_t>> out;
  out.swap(udp_out_);
  return out;
}

void ClientSession::send_tcp(const std::vector<std::uint8_t>& envelope) {
  const std::size_t before = tcp_out_.size();
  if (sealed_) {
    if (auto f = frames_out_.seal(envelope, net::kMaxClientFrameBytes)) {
      tcp_out_.insert(tcp_out_.end(), f->begin(), f->end());
    }
  } else {
    (void)net::append_frame(tcp_out_, envelope, net::kMaxClientFrameBytes);
  }
  stats_.bytes_up += tcp_out_.size() - before;
}

void ClientSession::send_fast(const std::vector<std::uint8_t>& envelope) {
  if (tcp_only_) return send_tcp(envelope);
  auto sealed =
      net::seal(keys_.tx, net::Direction::ClientToServer, client_id_, send_sequence_++, envelope);
  if (!sealed) return;
  stats_.bytes_up += sealed->size();
  ++stats_.datagrams_out;
  // Bounded: a transport that stopped draining loses the oldest (datagrams may be lost anyway).
  if (udp_out_.size() >= 256) udp_out_.erase(udp_out_.begin());
  udp_out_.push_back(std::move(*sealed));
}

void ClientSession::on_envelope(std::span<const std::uint8_t> bytes, bool udp,
                                std::int64_t now_us) {
  auto env = net::open_message(bytes);
  if (!env) {
    ++stats_.malformed;
    // Before Welcome nothing else can follow: a Welcome we cannot read ends the session.
    auto raw = net::open_envelope(bytes);
    if (state_ == SessionState::AwaitWelcome && raw &&
        (*raw)->message_type() == proto::Message::Welcome) {
      const auto v = (*raw)->message_as_Welcome()->protocol_version();
      if (v != net::kProtocolVersion) {
        return finish(proto::ErrorCode::BadVersion, "server speaks protocol version " +
                                                        std::to_string(v) + ", this client " +
                                                        std::to_string(net::kProtocolVersion));
      }
      return finish(proto::ErrorCode::Malformed, "bad Welcome: " + env.error().message);
    }
    return;  // a newer server's message type, or damage: dropped, counted
  }
  const auto type = (*env)->message_type();
  // The server's first frame is Accept (or a refusal); only then Welcome, sealed.
  if (state_ == SessionState::AwaitWelcome && type != proto::Message::Error &&
      type != proto::Message::Bye &&
      type != (sealed_ ? proto::Message::Welcome : proto::Message::Accept)) {
    ++stats_.malformed;
    return finish(proto::ErrorCode::Malformed,
                  "the server sent " + net::message_name(type) + " during the handshake");
  }
  switch (type) {
    case proto::Message::Accept:
      return on_accept(*(*env)->message_as_Accept());
    case proto::Message::Challenge:
      // Address validation: prove that this address is ours, from it.
      if (udp && !tcp_only_)
        send_fast(net::build_challenge_response((*env)->message_as_Challenge()->cookie()));
      return;
    case proto::Message::Welcome:
      return on_welcome(*(*env)->message_as_Welcome(), now_us);
    case proto::Message::Catalogue:
      on_catalogue(*(*env)->message_as_Catalogue());
      return check_loaded(now_us);
    case proto::Message::Meshes:
      on_meshes(*(*env)->message_as_Meshes());
      return check_loaded(now_us);
    case proto::Message::Snapshot:
      return on_snapshot(*(*env)->message_as_Snapshot(), now_us);
    case proto::Message::Correction:
      return on_correction(*(*env)->message_as_Correction());
    case proto::Message::Error:
      return on_error(*(*env)->message_as_Error(), now_us);
    case proto::Message::CommandResult:
      return on_command_result(*(*env)->message_as_CommandResult());
    case proto::Message::Pong: {
      const auto* p = (*env)->message_as_Pong();
      if (rtt_.add(p->client_time_us(), p->server_time_us(), static_cast<std::uint64_t>(now_us),
                   p->server_hold_us())) {
        ++stats_.pongs;
      }
      return;
    }
    case proto::Message::Redirect: {
      if (udp) return;  // TCP only: a datagram cannot send us elsewhere
      const auto* r = (*env)->message_as_Redirect();
      redirect_ = RedirectTarget{r->address()->str(), r->token() ? r->token()->str() : "",
                                 r->reason() ? r->reason()->str() : ""};
      emit({EventKind::Redirected, 0, proto::ErrorCode::None,
            redirect_->reason + " (to " + redirect_->address + ")"});
      return;
    }
    case proto::Message::Bye: {
      const auto* b = (*env)->message_as_Bye();
      return finish(proto::ErrorCode::None,
                    "server said bye: " + (b->reason() ? b->reason()->str() : std::string()));
    }
    default:
      (void)udp;
      return;  // not for clients: ignored
  }
}

void ClientSession::on_accept(const proto::Accept& m) {
  if (token_keys_) {
    keys_ = *token_keys_;
  } else {
    const auto* kx = m.key_exchange();
    if (!kx_ || kx == nullptr) {
      return finish(proto::ErrorCode::Malformed,
                    "Accept without key_exchange: the server is closed (it wants a connect token)");
    }
    auto keys = kx_->client_keys({kx->data(), kx->size()});
    if (!keys) return finish(proto::ErrorCode::Malformed, keys.error().message);
    keys_ = *keys;
    kx_.reset();
  }
  frames_out_ = net::FrameSealer(keys_.tx, net::Direction::ClientToServer);
  frames_in_ = net::FrameOpener(keys_.rx, net::Direction::ServerToClient);
  sealed_ = true;
}

void ClientSession::on_welcome(const proto::Welcome& m, std::int64_t now_us) {
  if (state_ != SessionState::AwaitWelcome) return;
  if (m.protocol_version() != net::kProtocolVersion) {
    return finish(proto::ErrorCode::BadVersion,
                  "server speaks protocol version " + std::to_string(m.protocol_version()) +
                      ", this client " + std::to_string(net::kProtocolVersion));
  }
  auto codec = net::codec_from_welcome(m);
  if (!codec) return finish(proto::ErrorCode::Malformed, "Welcome: " + codec.error().message);
  codec_ = *codec;
  client_id_ = m.client_id();
  tcp_only_ = opt_.tcp_only || m.udp_port() == 0;
  udp_port_ = tcp_only_ ? 0 : m.udp_port();
  tick_rate_ = std::max<std::uint16_t>(1, m.tick_rate());
  avatar_ = {m.avatar_head(), m.avatar_left_hand(), m.avatar_right_hand()};
  // spawn is optional on the wire (check_welcome): without it, the origin (found fuzzing).
  spawn_ = m.spawn() ? net::from_proto(*m.spawn()) : Pose{};
  own_ = spawn_avatar(spawn_);
  net::ReceiverConfig rc;
  rc.codec = codec_;
  rc.history_ticks = opt_.history_ticks;
  rc.as_of = m.snapshot_as_of();
  receiver_.emplace(rc);
  auto ic = opt_.interpolation;
  ic.tick_us = 1'000'000 / tick_rate_;
  buffer_ = InterpolationBuffer(ic);
  // The server learns our UDP endpoint from the first sealed datagram: a Ping now.
  send_ping(now_us);
  state_ = SessionState::Loading;
}

void ClientSession::on_catalogue(const proto::Catalogue& m) {
  catalogue_seen_ = true;
  if (const auto* removed = m.removed()) {
    for (flatbuffers::uoffset_t i = 0; i < removed->size(); ++i) {
      const std::uint64_t id = u64_at(*removed, i);
      auto it = models_.find(id);
      if (it == models_.end()) continue;
      const std::uint32_t e = it->second.entity;
      if (auto b = by_entity_.find(e); b != by_entity_.end() && b->second == id) {
        by_entity_.erase(b);
        buffer_.erase(e);
        if (e < pushed_present_.size()) pushed_present_[e] = 0;
      }
      models_.erase(it);
      emit({EventKind::ModelRemoved, id, proto::ErrorCode::None, {}});
    }
  }
  std::vector<std::uint64_t> wanted;
  if (m.entries()) {
    for (const auto* e : *m.entries()) {
      Model md;
      md.model_id = e->model_id();
      md.entity = e->entity();
      md.name = e->name() ? e->name()->str() : std::string();
      md.kind = e->kind();
      md.mesh_hash = e->mesh_hash();
      md.colour = colour_of(e->color());
      md.catalogue_pose = net::from_proto(*e->pose());
      md.streamed_only = e->streamed_only();
      if (auto b = by_entity_.find(md.entity); b != by_entity_.end() && b->second != md.model_id) {
        unhide(md.entity);  // the entity's previous model was hidden; this is another
      }
      if (md.streamed_only && !received_pose(md.entity)) hide(md.entity);
      if (md.mesh_hash != 0) {
        md.mesh = cache_->find(md.mesh_hash);
        if (md.mesh) {
          ++stats_.cache_hits;
        } else if (std::find(pending_meshes_.begin(), pending_meshes_.end(), md.mesh_hash) ==
                       pending_meshes_.end() &&
                   std::find(wanted.begin(), wanted.end(), md.mesh_hash) == wanted.end()) {
          wanted.push_back(md.mesh_hash);
        }
      }
      // An entity index reused by a new model: forget the old one's track.
      if (auto b = by_entity_.find(md.entity); b != by_entity_.end() && b->second != md.model_id) {
        models_.erase(b->second);
        buffer_.erase(md.entity);
        if (md.entity < pushed_present_.size()) pushed_present_[md.entity] = 0;
      }
      by_entity_[md.entity] = md.model_id;
      const bool added = !models_.contains(md.model_id);
      models_[md.model_id] = std::move(md);
      if (added) emit({EventKind::ModelAdded, e->model_id(), proto::ErrorCode::None, {}});
    }
  }
  for (std::size_t i = 0; i < wanted.size(); i += 1024) {
    const std::size_t n = std::min<std::size_t>(1024, wanted.size() - i);
    send_tcp(net::build_mesh_request(std::span(wanted).subspan(i, n)));
    ++stats_.mesh_requests;
    stats_.meshes_requested += n;
  }
  pending_meshes_.insert(pending_meshes_.end(), wanted.begin(), wanted.end());
}

void ClientSession::on_meshes(const proto::Meshes& m) {
  if (!m.meshes()) return;
  for (const auto* md : *m.meshes()) {
    auto mesh = std::make_shared<Mesh>();
    if (md->vertices()) {
      const auto& v = *md->vertices();
      mesh->vertices.reserve(v.size() / 3);
      for (flatbuffers::uoffset_t i = 0; i + 2 < v.size(); i += 3) {
        mesh->vertices.push_back({v[i], v[i + 1], v[i + 2]});
      }
    }
    if (md->indices()) {
      const auto& ix = *md->indices();
      mesh->triangles.reserve(ix.size() / 3);
      for (flatbuffers::uoffset_t i = 0; i + 2 < ix.size(); i += 3) {
        mesh->triangles.push_back({ix[i], ix[i + 1], ix[i + 2]});
      }
    }
    if (!validate_mesh(*mesh)) {
      ++stats_.malformed;
      continue;
    }
    ++stats_.meshes_received;
    std::shared_ptr<const Mesh> shared = mesh;
    cache_->insert(md->hash(), shared);
    std::erase(pending_meshes_, md->hash());
    for (auto& [id, model] : models_) {
      if (model.mesh_hash == md->hash()) model.mesh = shared;
    }
  }
}

void ClientSession::check_loaded(std::int64_t now_us) {
  if (state_ == SessionState::Loading && catalogue_seen_ && pending_meshes_.empty()) {
    state_ = SessionState::Streaming;
    streaming_since_ = now_us;
    next_input_us_ = now_us;
  }
}

void ClientSession::on_snapshot(const proto::Snapshot& m, std::int64_t now_us) {
  if (!receiver_) return;
  ++stats_.snapshot_parts;
  if (rtt_.has_sample()) {
    const double age_us =
        static_cast<double>(server_time(now_us)) - static_cast<double>(m.server_time_us());
    stats_.pose_age.add(age_us / 1000.0);
  }
  const auto status = receiver_->apply(m);
  if (status == net::PartStatus::NoBaseline || status == net::PartStatus::Malformed ||
      status == net::PartStatus::Stale) {
    ++stats_.snapshot_drops;
  }
  if (status != net::PartStatus::Completed) return;
  const auto tick = receiver_->latest_complete_tick();
  if (!tick || *tick <= last_acked_) return;
  ++stats_.ticks_completed;
  last_acked_ = *tick;
  send_fast(net::build_ack(*tick));
  ++stats_.acks_sent;
  const net::TickState* st = receiver_->state(*tick);
  if (!st) return;
  // Interest management: what the server culled is hidden until it is streamed again.
  for (std::uint32_t e : st->removed) {
    if (e < pushed_present_.size()) pushed_present_[e] = 0;
    buffer_.erase(e);
    if (!entity_hidden(e)) {
      hide(e);
      model_event(EventKind::ModelHidden, e);
    }
  }
  // As of (Welcome.snapshot_as_of): only what this tick set is newer than what was shown; a
  // value it inherited from its baseline may be older than one a newer tick already gave.
  const bool as_of = receiver_->config().as_of;
  const auto show = [&](std::uint32_t e) {
    unhide(e);
    model_event(EventKind::ModelShown, e);
  };
  if (as_of) {
    for (std::uint32_t e : st->set_by_tick) {
      if (entity_hidden(e) && st->has(e)) show(e);
    }
  } else {
    for (std::size_t k = 0; k < hidden_list_.size();) {
      const std::uint32_t e = hidden_list_[k];
      if (st->has(e)) {
        show(e);  // unhide swaps the last one into k
      } else {
        ++k;
      }
    }
  }
  if (!opt_.interpolate) return;
  // The entities whose resolved pose changed since the previously pushed tick.
  if (pushed_.size() < st->present.size()) {
    pushed_.resize(st->present.size());
    pushed_present_.resize(st->present.size(), 0);
  }
  changed_.clear();
  const auto push = [&](std::uint32_t e) {
    if (pushed_present_[e] && pushed_[e] == st->poses[e]) return;
    pushed_present_[e] = 1;
    pushed_[e] = st->poses[e];
    changed_.push_back({e, net::dequantise(codec_, st->poses[e])});
  };
  if (as_of) {
    for (std::uint32_t e : st->set_by_tick) {
      if (st->has(e)) push(e);
    }
    // New ones (an entity index reused by another model) that are shown, as of any tick.
    for (std::uint32_t e = 0; e < st->present.size(); ++e) {
      if (st->present[e] && !pushed_present_[e] && !entity_hidden(e)) push(e);
    }
  } else {
    for (std::uint32_t e = 0; e < st->present.size(); ++e) {
      if (st->present[e]) push(e);
    }
  }
  buffer_.push(*tick, static_cast<std::int64_t>(st->server_time_us), changed_, now_us);
}

void ClientSession::on_correction(const proto::Correction& m) {
  ++stats_.corrections;
  if (m.head()) own_.head = net::from_proto(*m.head());
  if (m.left_hand()) own_.left = net::from_proto(*m.left_hand());
  if (m.right_hand()) own_.right = net::from_proto(*m.right_hand());
  emit({EventKind::Corrected, avatar_[0], proto::ErrorCode::None,
        m.reason() ? m.reason()->str() : std::string()});
}

void ClientSession::on_error(const proto::Error& m, std::int64_t now_us) {
  ++stats_.errors;
  const std::string reason = m.reason() ? m.reason()->str() : std::string();
  const std::string name = proto::EnumNameErrorCode(m.code());
  if (m.fatal()) {
    // Refused before Welcome because the server's handshake pool was full: not this client's
    // fault, and over soon (docs/PROTOCOL.md, limits).
    if (state_ == SessionState::AwaitWelcome && m.code() == proto::ErrorCode::ServerFull &&
        reason.find("retry shortly") != std::string::npos && join_attempts_ < opt_.join_retries) {
      join_retry_at_ = now_us + (opt_.join_retry_us << std::min(join_attempts_, 20));
    }
    return finish(m.code(), "server error " + (name.empty() ? std::string("Internal") : name) +
                                ": " + reason);
  }
  emit({EventKind::ServerError, 0, m.code(), reason});
}

void ClientSession::on_command_result(const proto::CommandResult& m) {
  ++stats_.commands_refused;
  CommandResult r{m.sequence(), m.kind(), m.code(), m.target(),
                  m.reason() ? m.reason()->str() : std::string()};
  emit({EventKind::CommandRefused, r.target, proto::ErrorCode::None, r.reason});
  push_bounded(command_results_, std::move(r), opt_.max_events);
}

std::vector<CommandResult> ClientSession::take_command_results() {
  return drain(command_results_);
}

void ClientSession::advance(std::int64_t now_us) {
  if (closed() || state_ == SessionState::Connecting) return;
  if (state_ != SessionState::Streaming && now_us - started_us_ > opt_.handshake_timeout_us) {
    return finish(proto::ErrorCode::Timeout,
                  std::string("handshake timed out while ") + state_name(state_) + " after " +
                      std::to_string(opt_.handshake_timeout_us / 1000) + " ms");
  }
  if (now_us - last_received_us_ > opt_.idle_timeout_us) {
    return finish(
        proto::ErrorCode::Timeout,
        "nothing from the server for " + std::to_string(opt_.idle_timeout_us / 1000) + " ms");
  }
  if (state_ == SessionState::AwaitWelcome) return;
  if (now_us >= next_ping_us_) send_ping(now_us);
  if (state_ == SessionState::Streaming && now_us >= next_input_us_) {
    send_input(now_us);
    const auto period = static_cast<std::int64_t>(1e6 / opt_.input_rate_hz);
    next_input_us_ = std::max(next_input_us_ + period, now_us - period);
  }
}

void ClientSession::send_ping(std::int64_t now_us) {
  send_fast(net::build_ping({.client_time_us = static_cast<std::uint64_t>(now_us)}));
  ++stats_.pings_sent;
  next_ping_us_ = now_us + static_cast<std::int64_t>(1e6 / opt_.ping_rate_hz);
}

void ClientSession::send_input(std::int64_t now_us) {
  if (const auto origin = pose_source_origin_us(); source_ && origin) {
    own_ = source_->sample(static_cast<double>(now_us - *origin) * 1e-6);
  }
  net::InputInfo in;
  in.sequence = ++input_sequence_;
  in.client_time_us = static_cast<std::uint64_t>(now_us);
  in.head = own_.head;
  in.left_hand = own_.left;
  in.right_hand = own_.right;
  in.ack_tick = last_acked_;
  send_fast(net::build_input(in));
  ++stats_.inputs_sent;
}

void ClientSession::set_pose_source(std::shared_ptr<PoseSource> source) {
  source_ = std::move(source);
  source_origin_.reset();
}
void ClientSession::continue_pose_source(std::shared_ptr<PoseSource> source,
                                         std::int64_t origin_us) {
  source_ = std::move(source);
  source_origin_ = origin_us;
}
void ClientSession::set_head(const Pose& head) {
  source_.reset();
  source_origin_.reset();
  own_.head = head;
}
void ClientSession::set_hands(const Pose& left, const Pose& right) {
  source_.reset();
  source_origin_.reset();
  own_.left = left;
  own_.right = right;
}

bool ClientSession::grab(proto::Hand hand, std::uint64_t target, std::int64_t now_us) {
  if (!streaming() || !command_limit_.allow(static_cast<std::uint64_t>(now_us))) {
    ++stats_.commands_refused_locally;
    return false;
  }
  net::CommandInfo c;
  c.sequence = ++command_sequence_;
  c.kind = proto::CommandKind::Grab;
  c.hand = hand;
  c.target = target;
  send_tcp(net::build_command(c));
  ++stats_.commands_sent;
  return true;
}

bool ClientSession::release(proto::Hand hand, const Vec3& v, std::int64_t now_us) {
  if (!streaming() || !command_limit_.allow(static_cast<std::uint64_t>(now_us))) {
    ++stats_.commands_refused_locally;
    return false;
  }
  net::CommandInfo c;
  c.sequence = ++command_sequence_;
  c.kind = proto::CommandKind::Release;
  c.hand = hand;
  c.release_velocity = v;
  send_tcp(net::build_command(c));
  ++stats_.commands_sent;
  return true;
}

bool ClientSession::push(proto::Hand hand, std::uint64_t target, const Vec3& impulse,
                         std::int64_t now_us) {
  if (!streaming() || !command_limit_.allow(static_cast<std::uint64_t>(now_us))) {
    ++stats_.commands_refused_locally;
    return false;
  }
  net::CommandInfo c;
  c.sequence = ++command_sequence_;
  c.kind = proto::CommandKind::Push;
  c.hand = hand;
  c.target = target;
  c.impulse = impulse;
  send_tcp(net::build_command(c));
  ++stats_.commands_sent;
  return true;
}

void ClientSession::hide(std::uint32_t entity) {
  if (entity >= hidden_.size()) hidden_.resize(std::size_t{entity} + 1, 0);
  if (hidden_[entity]) return;
  hidden_[entity] = 1;
  hidden_list_.push_back(entity);
}

void ClientSession::unhide(std::uint32_t entity) {
  if (!entity_hidden(entity)) return;
  hidden_[entity] = 0;
  const auto it = std::find(hidden_list_.begin(), hidden_list_.end(), entity);
  if (it != hidden_list_.end()) {
    *it = hidden_list_.back();
    hidden_list_.pop_back();
  }
}

void ClientSession::model_event(EventKind kind, std::uint32_t entity) {
  if (auto it = by_entity_.find(entity); it != by_entity_.end()) {
    emit({kind, it->second, proto::ErrorCode::None, {}});
  }
}

std::optional<std::uint64_t> ClientSession::find_model(const std::string& name) const {
  for (const auto& [id, m] : models_) {
    if (m.name == name) return id;
  }
  return std::nullopt;
}

std::optional<Pose> ClientSession::received_pose(std::uint32_t entity) const {
  if (!receiver_) return std::nullopt;
  return receiver_->pose(entity);
}

std::optional<Pose> ClientSession::latest_pose(std::uint64_t model_id) const {
  auto it = models_.find(model_id);
  if (it == models_.end()) return std::nullopt;
  if (auto p = received_pose(it->second.entity)) return p;
  return it->second.catalogue_pose;
}

std::int64_t ClientSession::server_time(std::int64_t now_us) const {
  return static_cast<std::int64_t>(rtt_.server_time(static_cast<std::uint64_t>(now_us)));
}

std::optional<std::uint32_t> ClientSession::latest_tick() const {
  if (!receiver_) return std::nullopt;
  return receiver_->latest_complete_tick();
}

std::vector<ModelPose> ClientSession::poses_at(std::int64_t now_us) {
  std::vector<ModelPose> out;
  out.reserve(models_.size());
  if (opt_.interpolate && buffer_.newest_tick()) {
    const std::int64_t t = buffer_.render_time(server_time(now_us));
    for (const auto& ep : buffer_.sample(t)) {
      if (auto it = by_entity_.find(ep.entity); it != by_entity_.end()) {
        out.push_back({it->second, ep.pose});
      }
    }
  }
  // Models the buffer does not hold: the newest pose received, else the catalogue's.
  std::sort(out.begin(), out.end(),
            [](const ModelPose& a, const ModelPose& b) { return a.model_id < b.model_id; });
  std::vector<ModelPose> rest;
  for (const auto& [id, m] : models_) {
    if (entity_hidden(m.entity)) continue;
    const bool have = std::binary_search(
        out.begin(), out.end(), ModelPose{id, {}},
        [](const ModelPose& a, const ModelPose& b) { return a.model_id < b.model_id; });
    if (!have) rest.push_back({id, latest_pose(id).value_or(m.catalogue_pose)});
  }
  out.insert(out.end(), rest.begin(), rest.end());
  return out;
}

std::optional<Pose> ClientSession::pose_at(std::uint64_t model_id, std::int64_t now_us) {
  auto it = models_.find(model_id);
  if (it == models_.end() || entity_hidden(it->second.entity)) return std::nullopt;
  if (opt_.interpolate && buffer_.newest_tick()) {
    const std::int64_t t = buffer_.render_time(server_time(now_us));
    if (auto p = buffer_.pose_at(it->second.entity, t)) return p;
  }
  return latest_pose(model_id);
}

std::vector<Drawable> ClientSession::drawables(std::int64_t now_us) {
  std::vector<Drawable> out;
  for (const auto& mp : poses_at(now_us)) {
    const Model& m = models_.at(mp.model_id);
    // Our own head would fill the view from inside: skip it.
    if (!m.mesh || m.model_id == avatar_[0]) continue;
    out.push_back({m.mesh.get(), mp.pose, m.colour});
  }
  return out;
}

std::size_t ClientSession::models_in_view(std::int64_t now_us) {
  auto v = viewer();
  if (!v) return 0;
  std::size_t n = 0;
  for (const auto& mp : poses_at(now_us)) {
    const auto px = pixel_of(*v, mp.pose.p);
    if (px && (*px).x >= 0 && (*px).x < float(v->width) && (*px).y >= 0 &&
        (*px).y < float(v->height)) {
      ++n;
    }
  }
  return n;
}

Result<Viewer> ClientSession::viewer() const {
  return make_viewer(opt_.display, own_.head);
}

Result<ViewChain> ClientSession::view_chain(Convention c) const {
  return view_chain_for(opt_.display, own_.head, c);
}

}  // namespace vw::client
