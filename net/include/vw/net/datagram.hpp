#pragma once
// UDP datagrams sealed by the session key (ChaCha20-Poly1305 IETF AEAD, libsodium). Pure: the
// caller owns the socket and the sequence counters. Layout (docs/PROTOCOL.md, "Datagrams"):
//   0  u8[2] magic 'V' 'W'    2  u8 version (1)   3  u8 direction (0 c->s, 1 s->c)
//   4  u64 LE client id       12 u64 LE sequence  20 ciphertext of the envelope   end: 16-byte tag
// The 20-byte header is the associated data (authenticated, not encrypted); the nonce is
// u64 LE sequence ++ u32 LE direction, so it never repeats for a key as long as each side
// counts its sequence up from 0 and never reuses a number.
//
//   auto key = vw::net::SessionKey::random();              // server, at Welcome
//   auto dgram = vw::net::seal(key, Direction::ServerToClient, client_id, seq++, envelope);
//   // receive path: route by id, then open with that client's key and replay window
//   auto id = vw::net::peek_client_id(bytes);               // cheap, unauthenticated
//   auto opened = vw::net::open(key, Direction::ClientToServer, bytes, &window);
//   if (!opened) ++drops[opened.error().fault];           // spoofed, replayed, ...
//   else handle(opened->payload);                          // then open_message(payload)

#include <array>
#include <cstddef>
#include <cstdint>
#include <expected>
#include <span>
#include <string>
#include <vector>

#include "vw/geometry/types.hpp"

namespace vw::net {

inline constexpr std::size_t kMaxDatagramBytes = 1200;  // whole UDP payload, header and tag
inline constexpr std::size_t kDatagramHeaderBytes = 20;
inline constexpr std::size_t kDatagramTagBytes = 16;
// The largest envelope one datagram carries.
inline constexpr std::size_t kMaxDatagramPayload =
    kMaxDatagramBytes - kDatagramHeaderBytes - kDatagramTagBytes;  // 1164
inline constexpr std::uint8_t kDatagramMagic0 = 'V';
inline constexpr std::uint8_t kDatagramMagic1 = 'W';
inline constexpr std::uint8_t kDatagramVersion = 1;

enum class Direction : std::uint8_t { ClientToServer = 0, ServerToClient = 1 };

// 32 bytes per direction per session, from a connect token or a key agreement (channel.hpp).
struct SessionKey {
  std::array<std::uint8_t, 32> bytes{};

  static SessionKey random();  // randombytes_buf; libsodium is initialised once, thread-safely
  static Result<SessionKey> from_bytes(std::span<const std::uint8_t> bytes);  // exactly 32
  bool operator==(const SessionKey&) const = default;
};

struct DatagramHeader {
  std::uint8_t version = kDatagramVersion;
  Direction direction = Direction::ClientToServer;
  std::uint64_t client_id = 0;
  std::uint64_t sequence = 0;
};

struct OpenedDatagram {
  DatagramHeader header{};
  std::vector<std::uint8_t> payload{};  // the decrypted envelope
};

enum class DatagramFault : std::uint8_t {
  TooShort,        // shorter than header + tag
  TooLong,         // longer than kMaxDatagramBytes
  BadMagic,        // not ours
  BadVersion,      // another datagram version
  WrongDirection,  // a reflected datagram
  BadTag,          // authentication failed: spoofed, corrupted, or sealed with another key
  Replayed,        // this sequence number was already accepted
  TooOld,          // older than the replay window
  TooFarAhead,     // more than ReplayWindow::kMaxJump past the newest (or past 0 at first)
};
inline constexpr std::size_t kDatagramFaultCount = 9;
const char* fault_name(DatagramFault f);

struct DatagramError {
  DatagramFault fault;
  std::string message{};
};
template <class T>
using DatagramResult = std::expected<T, DatagramError>;

// Sliding window over the last 256 sequence numbers seen (a bitmap): duplicates, numbers older
// than newest - 255 and forward jumps over kMaxJump (so one datagram cannot move the window
// past the peer's numbers) are refused. One per receiving direction per session.
class ReplayWindow {
 public:
  static constexpr std::uint64_t kSize = 256;
  static constexpr std::uint64_t kMaxJump = 16384;  // over a minute of losses at 240 Hz
  enum class Verdict : std::uint8_t { Fresh, Replayed, TooOld, TooFarAhead };

  Verdict check(std::uint64_t sequence) const;  // does not mark
  void mark(std::uint64_t sequence);            // call only after authentication
  Verdict accept(std::uint64_t sequence);       // check, and mark when Fresh
  std::uint64_t newest() const { return newest_; }
  bool empty() const { return !any_; }

 private:
  std::array<std::uint64_t, kSize / 64> bits_{};  // bit (s % 256) set: s was received
  std::uint64_t newest_ = 0;
  bool any_ = false;
};

// Seals one envelope (payload <= kMaxDatagramPayload, else an error).
Result<std::vector<std::uint8_t>> seal(const SessionKey& key, Direction direction,
                                       std::uint64_t client_id, std::uint64_t sequence,
                                       std::span<const std::uint8_t> payload);

// Checks length, magic, version and direction, then (when `window` is given) refuses replays
// before decrypting, then authenticates and decrypts; the window is marked only after the tag
// checks out, so spoofed datagrams cannot advance it.
DatagramResult<OpenedDatagram> open(const SessionKey& key, Direction expected,
                                    std::span<const std::uint8_t> datagram,
                                    ReplayWindow* window = nullptr);

// The header fields, unauthenticated: for routing a datagram to its session before open().
DatagramResult<DatagramHeader> peek_header(std::span<const std::uint8_t> datagram);
DatagramResult<std::uint64_t> peek_client_id(std::span<const std::uint8_t> datagram);

}  // namespace vw::net
