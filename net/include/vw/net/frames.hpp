#pragma once
// TCP framing, envelope verification, typed message builders and semantic checks. Pure: bytes
// in, bytes out; no sockets, no clocks. docs/PROTOCOL.md is the contract.
//
//   // sending: build an envelope, frame it, write the frame to the socket
//   auto bytes = vw::net::build_ping({.client_time_us = now_us});
//   auto framed = vw::net::frame(bytes);                    // Result<std::vector<uint8_t>>
//   // receiving: feed what the socket gave, pop complete payloads, open, check, dispatch
//   vw::net::FrameReader reader(vw::net::kMaxClientFrameBytes);
//   if (auto fed = reader.feed(chunk); !fed) close(fed.error().message);
//   while (auto payload = reader.pop()) {
//     auto env = vw::net::open_envelope(*payload);          // Verifier: structure only
//     if (!env) { send Error{Malformed, env.error().message}; break; }
//     if (auto ok = vw::net::check_envelope(**env); !ok) ...;  // semantics: finite, unit, ...
//     switch ((*env)->message_type()) { case vw::proto::Message::Input: ... }
//   }
//   // a payload's span stays valid until the next feed().

#include <array>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "vw/geometry/pose.hpp"
#include "vw/geometry/types.hpp"
#include "vw/schema/vw_generated.h"

namespace vw::net {

// The protocol's major version: Hello.protocol_version must equal it (fields are only ever
// appended within a major version, so a peer ignores fields it does not know).
inline constexpr std::uint32_t kProtocolVersion = 2;

// Every envelope starts with this FlatBuffers file identifier (bytes 4..7), in every version.
inline constexpr std::string_view kEnvelopeIdentifier = "VWLD";

// TCP frame: u32 little-endian payload length, then that many bytes of Envelope.
inline constexpr std::size_t kFrameHeaderBytes = 4;
// Any frame a server sends, except those carrying Meshes.
inline constexpr std::size_t kMaxFrameBytes = std::size_t{1} << 20;  // 1 MiB
// A frame carrying a Meshes message (server -> client only): one mesh may be large.
inline constexpr std::size_t kMaxMeshesFrameBytes = std::size_t{16} << 20;  // 16 MiB
// Any frame a client sends: the server reads clients with this limit.
inline constexpr std::size_t kMaxClientFrameBytes = std::size_t{64} << 10;  // 64 KiB

// Verifier limits: nesting depth and the number of tables in one envelope.
inline constexpr int kVerifierMaxDepth = 16;
inline constexpr int kVerifierMaxTables = 1 << 17;

// Rate limits a server enforces (docs/PROTOCOL.md, "Limits"); RateLimiter in connection.hpp.
inline constexpr std::uint32_t kMaxInputHz = 120;            // Input messages per second
inline constexpr std::uint32_t kMaxCommandHz = 30;           // Command messages per second
inline constexpr std::uint32_t kMaxPingHz = 10;              // Ping messages per second
inline constexpr std::size_t kMaxNameBytes = 64;             // Hello.client_name
inline constexpr std::size_t kMaxTokenBytes = 1024;          // Hello.auth_token
inline constexpr std::size_t kMaxReasonBytes = 256;          // Error.reason, Bye.reason
inline constexpr std::size_t kMaxAddressBytes = 255;         // Redirect.address, "HOST:PORT"
inline constexpr std::size_t kMaxRedirectTokenBytes = 2048;  // Redirect.token (a whole token)
inline constexpr std::size_t kSessionKeyBytes = 32;          // each direction's key
inline constexpr std::size_t kKeyExchangeBytes = 32;         // Hello/Accept.key_exchange (X25519)
inline constexpr std::uint32_t kMaxEntities = 1u << 20;      // CatalogueEntry.entity, snapshots
inline constexpr std::size_t kMaxRepeatedPerPart = 256;      // Snapshot.repeated

// ---- Framing ----------------------------------------------------------------------------------

// The frame for one envelope: 4-byte LE length + the bytes. Fails when the envelope is empty
// or longer than max_frame_bytes.
Result<std::vector<std::uint8_t>> frame(std::span<const std::uint8_t> envelope,
                                        std::size_t max_frame_bytes = kMaxFrameBytes);
// The same, appended to `out` (one buffer for several frames, one write).
Result<void> append_frame(std::vector<std::uint8_t>& out, std::span<const std::uint8_t> envelope,
                          std::size_t max_frame_bytes = kMaxFrameBytes);

// Incremental reader of a TCP byte stream. It holds at most one partial frame plus the bytes of
// the last feed(); a header announcing an empty or oversize frame is a sticky error (the stream
// cannot be resynchronised: close the connection). Complete frames before the bad header can
// still be popped.
class FrameReader {
 public:
  explicit FrameReader(std::size_t max_frame_bytes = kMaxFrameBytes);

  Result<void> feed(std::span<const std::uint8_t> bytes);
  // The next complete payload (without its length prefix), valid until the next feed().
  std::optional<std::span<const std::uint8_t>> pop();

  bool failed() const { return failed_; }
  const std::string& error() const { return error_; }
  std::size_t buffered() const { return buffer_.size() - read_; }
  std::size_t max_frame_bytes() const { return max_frame_bytes_; }

 private:
  Result<void> check_header(std::uint32_t len);
  std::vector<std::uint8_t> buffer_{};
  std::size_t read_ = 0;
  std::size_t good_end_ = 0;  // after a failure: where the bad header starts
  std::size_t max_frame_bytes_;
  bool failed_ = false;
  std::string error_{};
};

// ---- Opening ----------------------------------------------------------------------------------

// Runs the FlatBuffers Verifier (identifier "VWLD", depth <= kVerifierMaxDepth, tables <=
// kVerifierMaxTables, size <= max_bytes) and refuses an envelope without a message. The
// pointer aliases `bytes`. A message type this version does not know is NOT an error here
// (check_envelope reports it; docs: receivers drop unknown messages).
Result<const proto::Envelope*> open_envelope(std::span<const std::uint8_t> bytes,
                                             std::size_t max_bytes = kMaxMeshesFrameBytes);

// Semantic checks after verification: what the Verifier cannot know (finite numbers, unit
// quaternions, enum ranges, string lengths, index ranges). Each error names the message, the
// field and what is wrong.
Result<void> check_envelope(const proto::Envelope& env);
Result<void> check_hello(const proto::Hello& m);
Result<void> check_welcome(const proto::Welcome& m);
Result<void> check_catalogue(const proto::Catalogue& m);
Result<void> check_mesh_request(const proto::MeshRequest& m);
Result<void> check_meshes(const proto::Meshes& m);
Result<void> check_snapshot(const proto::Snapshot& m);
Result<void> check_ack(const proto::Ack& m);
Result<void> check_input(const proto::Input& m);
Result<void> check_command(const proto::Command& m);
Result<void> check_correction(const proto::Correction& m);
Result<void> check_error(const proto::Error& m);
Result<void> check_ping(const proto::Ping& m);
Result<void> check_pong(const proto::Pong& m);
Result<void> check_bye(const proto::Bye& m);
Result<void> check_accept(const proto::Accept& m);
Result<void> check_command_result(const proto::CommandResult& m);
// A pose on the wire: finite, |q| within 1e-3 of 1. `what` names it in the error.
Result<void> check_pose(const proto::Pose& pose, std::string_view what);

// open_envelope + check_envelope: the one call a receive path needs.
Result<const proto::Envelope*> open_message(std::span<const std::uint8_t> bytes,
                                            std::size_t max_bytes = kMaxMeshesFrameBytes);

// "Hello", "Snapshot", ...; "Unknown(17)" for types newer than this version.
std::string message_name(proto::Message type);

// ---- Conversions ------------------------------------------------------------------------------

proto::Pose to_proto(const Pose& p);
Pose from_proto(const proto::Pose& p);
proto::Vec3 to_proto(const Vec3& v);
Vec3 from_proto(const proto::Vec3& v);

// ---- Builders: each returns the bytes of one finished Envelope --------------------------------

struct DisplayInfo {
  std::uint16_t width = 1920;
  std::uint16_t height = 1080;
  float fov_left = -0.785f;  // OpenXR angles from the view axis, radians
  float fov_right = 0.785f;
  float fov_up = 0.785f;
  float fov_down = -0.785f;
  float ipd = 0.064f;
};

struct HelloInfo {
  std::uint32_t protocol_version = kProtocolVersion;
  std::string client_name{};
  DisplayInfo display{};
  std::string auth_token{};  // a connect token's private part (token.hpp), or empty
  bool tcp_only = false;
  bool exact_poses = false;
  std::vector<std::uint8_t> key_exchange{};  // 32 bytes (X25519) for an open server, or empty
};

// The pose encoding in force, as Welcome carries it (see pose_codec.hpp, PoseCodecConfig).
struct WelcomeCodec {
  float position_step = 0.0005f;
  Vec3 world_min{-524.288f, -524.288f, -524.288f};
  std::uint8_t position_bits = 21;
  std::uint8_t rotation_bits = 13;
  bool exact_poses = false;
};

struct WelcomeInfo {
  std::uint32_t protocol_version = kProtocolVersion;
  std::uint64_t client_id = 0;
  std::uint16_t tick_rate = 60;
  std::uint32_t server_tick = 0;
  std::uint64_t server_time_us = 0;
  std::uint16_t udp_port = 0;  // 0 in TCP-only mode
  std::uint64_t avatar_head = 0;
  std::uint64_t avatar_left_hand = 0;
  std::uint64_t avatar_right_hand = 0;
  Pose spawn{};
  WelcomeCodec codec{};
  // Welcome.snapshot_as_of: this server lists Snapshot.repeated (docs/PROTOCOL.md, section 7).
  bool snapshot_as_of = false;
};

struct CatalogueEntryInfo {
  std::uint64_t model_id = 0;
  std::uint32_t entity = 0;  // the dense index snapshots use for this model
  std::string name{};
  proto::ModelKind kind = proto::ModelKind::Dynamic;
  std::uint64_t mesh_hash = 0;
  std::uint32_t color = 0xffffffffu;  // RGBA
  Pose pose{};
  bool streamed_only = false;  // show only once a snapshot carries it (culled avatars)
};

struct MeshDataInfo {
  std::uint64_t hash = 0;
  std::span<const float> vertices{};         // x, y, z per vertex
  std::span<const std::uint32_t> indices{};  // three per triangle
};

struct SnapshotInfo {
  std::uint32_t tick = 0;
  std::uint32_t baseline_tick = 0;  // 0: none (a full snapshot)
  std::uint64_t server_time_us = 0;
  std::uint16_t part = 0;
  std::uint16_t part_count = 1;
  std::uint32_t body_count = 0;
  std::span<const std::uint8_t> data{};       // the bit-packed records (snapshot.hpp)
  std::span<const std::uint32_t> removed{};   // entities to forget (part 0 only), ascending
  float time_dilation = 1.0f;                 // world seconds per wall second
  std::span<const std::uint32_t> repeated{};  // at their baseline pose as of this tick, ascending
};

struct InputInfo {
  std::uint32_t sequence = 0;
  std::uint64_t client_time_us = 0;
  Pose head{};
  Pose left_hand{};
  Pose right_hand{};
  std::uint32_t ack_tick = 0;
};

struct CommandInfo {
  std::uint32_t sequence = 0;
  proto::CommandKind kind = proto::CommandKind::Grab;
  proto::Hand hand = proto::Hand::Right;
  std::uint64_t target = 0;
  Vec3 impulse{0, 0, 0};
  Vec3 release_velocity{0, 0, 0};
};

struct CorrectionInfo {
  std::uint32_t input_sequence = 0;
  std::string reason{};
  Pose head{};
  Pose left_hand{};
  Pose right_hand{};
};

// The answer to a refused Command (docs/PROTOCOL.md, "Commands").
struct CommandResultInfo {
  std::uint32_t sequence = 0;
  proto::CommandKind kind = proto::CommandKind::Grab;
  proto::CommandCode code = proto::CommandCode::Failed;
  std::uint64_t target = 0;
  std::string reason{};
};

struct PingInfo {
  std::uint64_t client_time_us = 0;
};

struct PongInfo {
  std::uint64_t client_time_us = 0;  // echoed from the Ping
  std::uint64_t server_time_us = 0;
  std::uint32_t server_tick = 0;
  std::uint32_t server_hold_us = 0;  // how long the Ping waited in the server before the Pong
};

std::vector<std::uint8_t> build_hello(const HelloInfo& m);
std::vector<std::uint8_t> build_welcome(const WelcomeInfo& m);
// The plain answer to an accepted Hello; key_exchange: the server's X25519 key, or empty.
std::vector<std::uint8_t> build_accept(std::span<const std::uint8_t> key_exchange);
std::vector<std::uint8_t> build_challenge(std::uint64_t cookie);
std::vector<std::uint8_t> build_challenge_response(std::uint64_t cookie);
std::vector<std::uint8_t> build_catalogue(std::uint32_t tick,
                                          std::span<const CatalogueEntryInfo> entries,
                                          std::span<const std::uint64_t> removed = {});
std::vector<std::uint8_t> build_mesh_request(std::span<const std::uint64_t> hashes);
std::vector<std::uint8_t> build_meshes(std::span<const MeshDataInfo> meshes);
std::vector<std::uint8_t> build_snapshot(const SnapshotInfo& m);
std::vector<std::uint8_t> build_ack(std::uint32_t tick);
std::vector<std::uint8_t> build_input(const InputInfo& m);
std::vector<std::uint8_t> build_command(const CommandInfo& m);
std::vector<std::uint8_t> build_correction(const CorrectionInfo& m);
std::vector<std::uint8_t> build_error(proto::ErrorCode code, std::string_view reason, bool fatal);
std::vector<std::uint8_t> build_command_result(const CommandResultInfo& m);
std::vector<std::uint8_t> build_ping(const PingInfo& m);
std::vector<std::uint8_t> build_pong(const PongInfo& m);
std::vector<std::uint8_t> build_bye(std::string_view reason);
// Connect to `address` (or the WebSocket at `web_address`/ws) with `token` (docs/PROTOCOL.md,
// "Redirect").
std::vector<std::uint8_t> build_redirect(std::string_view address, std::string_view token,
                                         std::string_view reason,
                                         std::string_view web_address = {});

// The envelope size of a Snapshot with `data_bytes` bytes of data and `removed` entities
// removed, an upper bound (the snapshot sender sizes its parts with it).
std::size_t snapshot_envelope_bytes(std::size_t data_bytes, std::size_t removed = 0,
                                    std::size_t repeated = 0);

}  // namespace vw::net
