// Session keys by X25519 agreement, and sealed TCP frames (ChaCha20-Poly1305 IETF).
#include "vw/net/channel.hpp"

#include <sodium.h>

#include <cstring>

#include "sodium_init.hpp"
#include "vw/net/frames.hpp"

namespace vw::net {

static_assert(crypto_kx_PUBLICKEYBYTES == kKeyExchangeBytes);
static_assert(crypto_kx_SECRETKEYBYTES == 32);
static_assert(crypto_kx_SESSIONKEYBYTES == 32);
static_assert(crypto_aead_chacha20poly1305_ietf_ABYTES == kFrameTagBytes);

namespace {

std::array<std::uint8_t, 12> frame_nonce(Direction d, std::uint64_t number) {
  std::array<std::uint8_t, 12> n{};
  for (int i = 0; i < 8; ++i) n[i] = static_cast<std::uint8_t>(number >> (8 * i));
  n[8] = static_cast<std::uint8_t>(d);
  return n;
}

std::array<std::uint8_t, 4> length_prefix(std::size_t n) {
  return {static_cast<std::uint8_t>(n), static_cast<std::uint8_t>(n >> 8),
          static_cast<std::uint8_t>(n >> 16), static_cast<std::uint8_t>(n >> 24)};
}

}  // namespace

KeyExchange KeyExchange::generate() {
  ensure_sodium();
  KeyExchange k;
  crypto_kx_keypair(k.public_.data(), k.secret_.data());
  return k;
}

KeyExchange::~KeyExchange() {
  sodium_memzero(secret_.data(), secret_.size());
}

Result<SessionKeys> KeyExchange::client_keys(std::span<const std::uint8_t> server_public) const {
  if (server_public.size() != kKeyExchangeBytes) {
    return fail("key exchange: the server's public key has " +
                std::to_string(server_public.size()) + " bytes, expected 32");
  }
  SessionKeys k;
  if (crypto_kx_client_session_keys(k.rx.bytes.data(), k.tx.bytes.data(), public_.data(),
                                    secret_.data(), server_public.data()) != 0) {
    return fail("key exchange: the server's public key is not a valid X25519 key");
  }
  return k;
}

Result<SessionKeys> KeyExchange::server_keys(std::span<const std::uint8_t> client_public) const {
  if (client_public.size() != kKeyExchangeBytes) {
    return fail("Hello.key_exchange has " + std::to_string(client_public.size()) +
                " bytes, expected 32 (an X25519 public key)");
  }
  SessionKeys k;
  if (crypto_kx_server_session_keys(k.rx.bytes.data(), k.tx.bytes.data(), public_.data(),
                                    secret_.data(), client_public.data()) != 0) {
    return fail("Hello.key_exchange is not a valid X25519 public key");
  }
  return k;
}

Result<std::vector<std::uint8_t>> FrameSealer::seal(std::span<const std::uint8_t> envelope,
                                                    std::size_t max_frame_bytes) {
  const std::size_t n = envelope.size() + kFrameTagBytes;
  if (envelope.empty() || n > max_frame_bytes) {
    return fail("sealed frame: " + std::to_string(n) + " bytes, over the limit of " +
                std::to_string(max_frame_bytes));
  }
  ensure_sodium();
  std::vector<std::uint8_t> out(kFrameHeaderBytes + n);
  const auto prefix = length_prefix(n);
  std::memcpy(out.data(), prefix.data(), prefix.size());
  const auto nonce = frame_nonce(direction_, next_++);
  unsigned long long clen = 0;
  crypto_aead_chacha20poly1305_ietf_encrypt(out.data() + kFrameHeaderBytes, &clen, envelope.data(),
                                            envelope.size(), prefix.data(), prefix.size(), nullptr,
                                            nonce.data(), key_.bytes.data());
  return out;
}

Result<std::vector<std::uint8_t>> FrameOpener::open(std::span<const std::uint8_t> payload) {
  if (failed_) return fail("sealed frame: the stream already failed to authenticate");
  if (payload.size() <= kFrameTagBytes) {
    failed_ = true;
    return fail("sealed frame: " + std::to_string(payload.size()) +
                " bytes, too short for an envelope and its tag");
  }
  ensure_sodium();
  std::vector<std::uint8_t> out(payload.size() - kFrameTagBytes);
  const auto prefix = length_prefix(payload.size());
  const auto nonce = frame_nonce(direction_, next_);
  unsigned long long mlen = 0;
  if (crypto_aead_chacha20poly1305_ietf_decrypt(out.data(), &mlen, nullptr, payload.data(),
                                                payload.size(), prefix.data(), prefix.size(),
                                                nonce.data(), key_.bytes.data()) != 0) {
    failed_ = true;
    return fail("sealed frame " + std::to_string(next_) +
                ": authentication failed (changed, replayed, reordered or injected bytes)");
  }
  ++next_;
  return out;
}

}  // namespace vw::net
