#pragma once
// The client's protocol core: one session with the server as a pure object of bytes and time
// (yojimbo's connection model). The transport (connection.hpp) feeds it what the sockets gave
// and writes what it queues; every time is the local steady clock in microseconds, passed in.
//
//   vw::client::ClientSession s({.name = "alice"});
//   s.on_connected(now);                        // queues Hello
//   s.on_tcp_bytes(bytes, now);                 // Welcome, Catalogue, Meshes, Corrections, ...
//   s.on_datagram(bytes, now);                  // sealed snapshots and pongs
//   s.advance(now);                             // inputs at the client's rate, pings, timeouts
//   write(s.take_tcp_bytes()); for (auto& d : s.take_datagrams()) send(d);
//   for (auto& mp : s.poses_at(now)) draw(s.models().at(mp.model_id), mp.pose);
//
// Handshake: Hello -> Accept (then every frame is sealed) -> Welcome -> Catalogue(s) -> MeshRequest
// (hashes not in the cache) -> Meshes -> Streaming. Snapshots are applied by a SnapshotReceiver and
// acked per complete tick; each complete tick pushes the entities whose pose changed into the
// interpolation buffer.

#include <array>
#include <cstddef>
#include <cstdint>
#include <deque>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <span>
#include <string>
#include <unordered_map>
#include <vector>

#include "vw/client/interpolation.hpp"
#include "vw/client/motion.hpp"
#include "vw/client/render.hpp"
#include "vw/client/view.hpp"
#include "vw/geometry/mesh.hpp"
#include "vw/geometry/pose.hpp"
#include "vw/net/channel.hpp"
#include "vw/net/connection.hpp"
#include "vw/net/datagram.hpp"
#include "vw/net/frames.hpp"
#include "vw/net/snapshot.hpp"

namespace vw::client {

// Meshes by content hash, shared by every session of a process (thread-safe). With a directory,
// meshes are also read from and written to `<dir>/<hash as 16 hex digits>.vwmesh` (u32 vertex
// count, u32 triangle count, floats, u32 indices; little-endian).
class MeshCache {
 public:
  explicit MeshCache(std::string dir = {});
  std::shared_ptr<const Mesh> find(std::uint64_t hash);
  void insert(std::uint64_t hash, std::shared_ptr<const Mesh> mesh);
  std::size_t size() const;
  const std::string& dir() const { return dir_; }

 private:
  mutable std::mutex mutex_;
  std::unordered_map<std::uint64_t, std::shared_ptr<const Mesh>> meshes_;
  std::string dir_;
};

enum class SessionState : std::uint8_t { Connecting, AwaitWelcome, Loading, Streaming, Closed };
const char* state_name(SessionState s);

struct ClientOptions {
  std::string name = "client";
  // A connect token ("vwt1...", from the application's backend or vwtoken) for a closed
  // server; empty: join an open server (keys by X25519 agreement).
  std::string auth_token{};
  DisplayConfig display = default_display();
  bool tcp_only = false;
  bool exact_poses = false;
  double input_rate_hz = 60;                      // at most net::kMaxInputHz
  double ping_rate_hz = 2;                        // at most net::kMaxPingHz
  std::int64_t handshake_timeout_us = 5'000'000;  // connect to Streaming
  std::int64_t idle_timeout_us = 5'000'000;       // nothing received for this long: closed
  bool interpolate = true;  // false: no jitter buffer (bots: memory), poses are the newest
  InterpolationConfig interpolation{};  // tick_us is taken from Welcome.tick_rate
  std::uint32_t history_ticks = 128;    // complete snapshot ticks kept as baselines
  std::size_t max_events = 4096;        // older events are dropped beyond this
  // A join refused with "retry shortly" (the server's handshake pool was full) is tried again,
  // as a person would: at most this many times, join_retry_us after the refusal, doubling.
  int join_retries = 5;
  std::int64_t join_retry_us = 250'000;

  static DisplayConfig default_display();  // 1280 x 720, 90 degrees vertical
};

struct Model {
  std::uint64_t model_id = 0;
  std::uint32_t entity = 0;
  std::string name;
  proto::ModelKind kind = proto::ModelKind::Stationary;
  std::uint64_t mesh_hash = 0;
  Rgba8 colour{};
  Pose catalogue_pose{};               // the pose at the catalogue's tick
  bool streamed_only = false;          // not shown before a snapshot carries it
  std::shared_ptr<const Mesh> mesh{};  // null until the mesh arrived
};

struct ModelPose {
  std::uint64_t model_id = 0;
  Pose pose{};
};

enum class EventKind : std::uint8_t {
  ModelAdded,
  ModelRemoved,
  Corrected,       // the server overrode our own head or hands (reason)
  ServerError,     // a non-fatal Error (code, reason), e.g. a refused command
  Disconnected,    // the session ended (code, reason)
  ModelHidden,     // the server stopped streaming it (out of sight): not drawn until shown
  ModelShown,      // streamed again after ModelHidden
  CommandRefused,  // the server refused one of our commands (model_id: its target; reason);
                   // the typed result is in take_command_results()
  Redirected,      // the server sent Redirect (reason); Connection follows it by itself
};
struct Event {
  EventKind kind = EventKind::ModelAdded;
  std::uint64_t model_id = 0;
  proto::ErrorCode code = proto::ErrorCode::None;
  std::string reason{};
};
const char* event_name(EventKind k);

// A refused command, as the server's CommandResult told it (docs/PROTOCOL.md, "Commands").
struct CommandResult {
  std::uint32_t sequence = 0;  // the command's, as last_command_sequence() gave it
  proto::CommandKind kind = proto::CommandKind::Grab;
  proto::CommandCode code = proto::CommandCode::Failed;
  std::uint64_t target = 0;
  std::string reason{};
};

// Pose age at receipt, in milliseconds: 0.05 ms buckets to 50 ms, 1 ms buckets to 1050 ms, 100 ms
// buckets to 61,050 ms, then one overflow bucket (its percentiles read the maximum). Fixed size
// (about 10 KiB), mergeable. (With the overflow bucket at 1050 ms, an overloaded run's ages of a
// few seconds all read as the run's single worst one, in every percentile.)
class AgeHistogram {
 public:
  void add(double ms);
  void merge(const AgeHistogram& o);
  std::uint64_t count() const { return count_; }
  double percentile(double p) const;  // p in [0, 100]; 0 when empty
  double max_ms() const { return max_; }

 private:
  static constexpr std::size_t kFine = 1000, kCoarse = 1000, kSeconds = 600;
  std::array<std::uint32_t, kFine + kCoarse + kSeconds + 1> buckets_{};
  std::uint64_t count_ = 0;
  double max_ = 0;
};

struct SessionStats {
  std::uint64_t bytes_down = 0, bytes_up = 0;  // TCP payload + UDP payload
  std::uint64_t frames_in = 0, datagrams_in = 0, datagrams_out = 0, datagrams_rejected = 0;
  std::uint64_t snapshot_parts = 0, ticks_completed = 0, snapshot_drops = 0;
  std::uint64_t acks_sent = 0, inputs_sent = 0, pings_sent = 0, pongs = 0;
  std::uint64_t commands_sent = 0, commands_refused_locally = 0;
  std::uint64_t corrections = 0, errors = 0, malformed = 0, commands_refused = 0;
  std::uint64_t mesh_requests = 0, meshes_requested = 0, meshes_received = 0, cache_hits = 0;
  AgeHistogram pose_age;  // server tick time to arrival, measured clock offset applied
};

// Redirect (docs/PROTOCOL.md, "Redirect"): the server this session should move to.
struct RedirectTarget {
  std::string address;  // "HOST:PORT"
  std::string token;    // ClientOptions::auth_token for the new session ("vwt1." or "vwh1.")
  std::string reason;
};

class ClientSession {
 public:
  explicit ClientSession(ClientOptions options = {}, std::shared_ptr<MeshCache> cache = nullptr);

  // ---- transport in ----
  void on_connected(std::int64_t now_us);  // TCP is up: queues Hello
  void on_tcp_bytes(std::span<const std::uint8_t> bytes, std::int64_t now_us);
  void on_datagram(std::span<const std::uint8_t> bytes, std::int64_t now_us);
  void on_transport_closed(const std::string& reason, std::int64_t now_us);
  // Timers: Input at the client's rate, Ping, handshake and idle timeouts.
  void advance(std::int64_t now_us);
  // Bye, then Closed (the transport flushes take_tcp_bytes() and closes).
  void close(const std::string& reason, std::int64_t now_us);

  // ---- transport out ----
  std::vector<std::uint8_t> take_tcp_bytes();
  std::vector<std::vector<std::uint8_t>> take_datagrams();
  bool has_output() const { return !tcp_out_.empty() || !udp_out_.empty(); }
  std::uint16_t udp_port() const { return udp_port_; }  // 0: TCP only

  // ---- state ----
  SessionState state() const { return state_; }
  bool streaming() const { return state_ == SessionState::Streaming; }
  bool closed() const { return state_ == SessionState::Closed; }
  const std::string& close_reason() const { return close_reason_; }
  proto::ErrorCode close_code() const { return close_code_; }
  bool tcp_only() const { return tcp_only_; }
  std::uint64_t client_id() const { return client_id_; }
  std::uint16_t tick_rate() const { return tick_rate_; }
  const Pose& spawn() const { return spawn_; }
  const std::array<std::uint64_t, 3>& avatar_ids() const { return avatar_; }  // head, l, r
  const ClientOptions& options() const { return opt_; }
  std::optional<std::int64_t> streaming_since_us() const { return streaming_since_; }

  // ---- joining again ----
  // Closed by a refusal that says "retry shortly", with retries left: when to try again. The
  // transport then opens a new connection, calls retry_join() and on_connected() as at first.
  std::optional<std::int64_t> join_retry_at() const { return join_retry_at_; }
  // From join_retry_at() on: the session starts afresh (Connecting; the options, mesh cache and
  // pose source kept). False, and nothing changes, when no retry is due.
  bool retry_join(std::int64_t now_us);
  int join_attempts() const { return join_attempts_; }  // retries made so far

  // ---- our own avatar ----
  // A pose source drives head and hands from the streaming start (scripted, trace); set_head
  // and set_hands switch to fixed poses.
  void set_pose_source(std::shared_ptr<PoseSource> source);
  void set_head(const Pose& head);
  void set_hands(const Pose& left, const Pose& right);
  const AvatarPose& avatar_pose() const { return own_; }
  // The pose source and the time its t = 0 stands for (the streaming start unless continued):
  // a session that follows a Redirect continues the same source on the same clock.
  std::shared_ptr<PoseSource> pose_source() const { return source_; }
  std::optional<std::int64_t> pose_source_origin_us() const {
    return source_origin_ ? source_origin_ : streaming_since_;
  }
  void continue_pose_source(std::shared_ptr<PoseSource> source, std::int64_t origin_us);
  // The shown session's interpolation delay and jitter, taken over by the one replacing it.
  void continue_interpolation(const ClientSession& shown) { buffer_.continue_delay(shown.buffer_); }
  // The newest Redirect the server sent, if any.
  const std::optional<RedirectTarget>& redirect() const { return redirect_; }

  // ---- commands (TCP; at most net::kMaxCommandHz, more are refused here) ----
  bool grab(proto::Hand hand, std::uint64_t target, std::int64_t now_us);
  bool release(proto::Hand hand, const Vec3& throw_velocity, std::int64_t now_us);
  bool push(proto::Hand hand, std::uint64_t target, const Vec3& impulse, std::int64_t now_us);
  // The sequence of the last command sent (0 before any): what a CommandResult names.
  std::uint32_t last_command_sequence() const { return command_sequence_; }
  // Refusals received since the last call, oldest first (at most max_events are kept).
  std::vector<CommandResult> take_command_results();

  // ---- the world ----
  const std::map<std::uint64_t, Model>& models() const { return models_; }
  std::optional<std::uint64_t> find_model(const std::string& name) const;
  // Every model's pose at the render time for `now_us` (interpolated; newest known when
  // interpolation is off; the catalogue pose before any snapshot carried it).
  std::vector<ModelPose> poses_at(std::int64_t now_us);
  std::optional<Pose> pose_at(std::uint64_t model_id, std::int64_t now_us);
  std::optional<Pose> latest_pose(std::uint64_t model_id) const;  // newest received
  // The newest pose a snapshot carried for the entity; none before that, or once the server
  // removed it (interest management culled it).
  std::optional<Pose> received_pose(std::uint32_t entity) const;
  // Models with meshes, at their poses for `now_us`, coloured: what render() draws.
  std::vector<Drawable> drawables(std::int64_t now_us);
  std::size_t models_in_view(std::int64_t now_us);

  // ---- view (our own head, our display) ----
  Result<Viewer> viewer() const;
  Result<ViewChain> view_chain(Convention c = Convention::Book) const;

  // ---- clock ----
  const net::RttEstimator& rtt() const { return rtt_; }
  std::int64_t server_time(std::int64_t now_us) const;
  std::int64_t interpolation_delay_us() const { return buffer_.delay_us(); }
  const InterpolationBuffer& buffer() const { return buffer_; }
  std::optional<std::uint32_t> latest_tick() const;

  std::vector<Event> take_events();
  const SessionStats& stats() const { return stats_; }

 private:
  void on_envelope(std::span<const std::uint8_t> bytes, bool udp, std::int64_t now_us);
  void on_accept(const proto::Accept& m);
  void on_welcome(const proto::Welcome& m, std::int64_t now_us);
  void on_catalogue(const proto::Catalogue& m);
  void on_meshes(const proto::Meshes& m);
  void on_snapshot(const proto::Snapshot& m, std::int64_t now_us);
  void on_correction(const proto::Correction& m);
  void on_error(const proto::Error& m, std::int64_t now_us);
  void on_command_result(const proto::CommandResult& m);
  void check_loaded(std::int64_t now_us);
  void send_tcp(const std::vector<std::uint8_t>& envelope);
  void send_fast(const std::vector<std::uint8_t>& envelope);  // UDP, or TCP when TCP only
  void send_input(std::int64_t now_us);
  void send_ping(std::int64_t now_us);
  void finish(proto::ErrorCode code, const std::string& reason);
  void emit(Event e);

  ClientOptions opt_;
  std::shared_ptr<MeshCache> cache_;
  SessionState state_ = SessionState::Connecting;
  std::string close_reason_;
  proto::ErrorCode close_code_ = proto::ErrorCode::None;
  std::int64_t started_us_ = 0, last_received_us_ = 0;
  std::optional<std::int64_t> streaming_since_;
  bool catalogue_seen_ = false;

  net::FrameReader reader_;
  std::vector<std::uint8_t> tcp_out_;
  std::vector<std::vector<std::uint8_t>> udp_out_;

  std::uint64_t client_id_ = 0;
  net::SessionKeys keys_{};                     // tx: client -> server, rx: server -> client
  std::optional<net::KeyExchange> kx_;          // an open server's key agreement
  std::optional<net::SessionKeys> token_keys_;  // a closed server's, from the connect token
  bool sealed_ = false;                         // after Accept: every frame both ways
  net::FrameSealer frames_out_;
  net::FrameOpener frames_in_;
  net::ReplayWindow window_;
  std::uint64_t send_sequence_ = 0;
  std::uint16_t udp_port_ = 0, tick_rate_ = 60;
  bool tcp_only_ = false;
  std::array<std::uint64_t, 3> avatar_{};
  Pose spawn_{};
  net::PoseCodecConfig codec_{};
  std::optional<net::SnapshotReceiver> receiver_;

  std::map<std::uint64_t, Model> models_;
  std::unordered_map<std::uint32_t, std::uint64_t> by_entity_;
  std::vector<std::uint64_t> pending_meshes_;  // requested, not yet received

  InterpolationBuffer buffer_;
  std::vector<net::QuantisedPose> pushed_;  // per entity: the value last pushed
  std::vector<std::uint8_t> pushed_present_;
  std::vector<std::uint8_t> hidden_;        // per entity: removed by the server, not streamed since
  std::vector<std::uint32_t> hidden_list_;  // the entities with hidden_ set
  bool entity_hidden(std::uint32_t e) const { return e < hidden_.size() && hidden_[e] != 0; }
  void model_event(EventKind kind, std::uint32_t entity);
  void hide(std::uint32_t entity);
  void unhide(std::uint32_t entity);
  std::vector<EntityPose> changed_;

  std::shared_ptr<PoseSource> source_;
  std::optional<std::int64_t> source_origin_;
  std::optional<RedirectTarget> redirect_;
  AvatarPose own_{};
  std::uint32_t input_sequence_ = 0, command_sequence_ = 0;
  std::int64_t next_input_us_ = 0, next_ping_us_ = 0;
  std::uint32_t last_acked_ = 0;
  net::RttEstimator rtt_;
  net::RateLimiter command_limit_{net::kMaxCommandHz, net::kMaxCommandHz / 4.0};

  std::deque<Event> events_;
  std::deque<CommandResult> command_results_;
  SessionStats stats_;
  std::optional<std::int64_t> join_retry_at_;
  int join_attempts_ = 0;
};

}  // namespace vw::client
