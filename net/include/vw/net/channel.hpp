#pragma once
// The session's keys and the sealed TCP channel (docs/PROTOCOL.md, sections 4 and 5). Pure:
// bytes in, bytes out, libsodium's AEAD; the caller owns the socket.
//
// Keys come from a connect token (closed servers) or from an X25519 key agreement (open
// servers); they never travel. Each direction has its own key. After Accept every TCP frame is
// sealed: the frame's payload is ChaCha20-Poly1305 IETF ciphertext + tag, the nonce the frame's
// number in its direction (u64 LE, counted from 0) ++ u32 LE direction, the associated data the
// 4-byte length prefix. TCP keeps order, so the numbers are implicit: a frame dropped, replayed,
// reordered or changed fails to open and the connection ends.
//
//   auto kx = vw::net::KeyExchange::generate();           // client: its public key in Hello
//   auto keys = kx.client_keys(accept_public);             // after Accept
//   vw::net::FrameSealer out(keys->tx, Direction::ClientToServer);
//   vw::net::FrameOpener in(keys->rx, Direction::ServerToClient);
//   auto frame = out.seal(envelope);                       // length prefix + ciphertext + tag
//   auto envelope = in.open(payload);                       // a payload from FrameReader::pop()

#include <array>
#include <cstddef>
#include <cstdint>
#include <span>
#include <vector>

#include "vw/geometry/types.hpp"
#include "vw/net/datagram.hpp"
#include "vw/net/frames.hpp"

namespace vw::net {

inline constexpr std::size_t kFrameTagBytes = 16;  // Poly1305 tag on every sealed frame

// One session's keys, as one side sees them: tx seals what it sends, rx opens what it receives.
struct SessionKeys {
  SessionKey tx, rx;
};

// An ephemeral X25519 key pair (crypto_kx): both sides derive the same two keys, each direction
// its own (libsodium's client/server session keys).
class KeyExchange {
 public:
  static KeyExchange generate();
  const std::array<std::uint8_t, kKeyExchangeBytes>& public_key() const { return public_; }
  // The client's keys from the server's public key (Accept.key_exchange).
  Result<SessionKeys> client_keys(std::span<const std::uint8_t> server_public) const;
  // The server's keys from the client's public key (Hello.key_exchange).
  Result<SessionKeys> server_keys(std::span<const std::uint8_t> client_public) const;
  ~KeyExchange();

 private:
  std::array<std::uint8_t, kKeyExchangeBytes> public_{};
  std::array<std::uint8_t, 32> secret_{};
};

// Seals the frames of one direction, numbering them 0, 1, 2, ...
class FrameSealer {
 public:
  FrameSealer() = default;
  FrameSealer(const SessionKey& key, Direction direction) : key_(key), direction_(direction) {}
  // The whole frame (length prefix included) for one envelope; fails when the sealed payload
  // would exceed max_frame_bytes.
  Result<std::vector<std::uint8_t>> seal(std::span<const std::uint8_t> envelope,
                                         std::size_t max_frame_bytes);
  std::uint64_t sealed() const { return next_; }

 private:
  SessionKey key_{};
  Direction direction_ = Direction::ClientToServer;
  std::uint64_t next_ = 0;
};

// Opens the frames of one direction in order; any failure is final (the stream is not ours).
class FrameOpener {
 public:
  FrameOpener() = default;
  FrameOpener(const SessionKey& key, Direction direction) : key_(key), direction_(direction) {}
  // A payload as FrameReader::pop() gives it (without the length prefix).
  Result<std::vector<std::uint8_t>> open(std::span<const std::uint8_t> payload);
  std::uint64_t opened() const { return next_; }

 private:
  SessionKey key_{};
  Direction direction_ = Direction::ServerToClient;
  std::uint64_t next_ = 0;
  bool failed_ = false;
};

}  // namespace vw::net
