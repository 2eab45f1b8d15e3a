// Sealed datagrams: ChaCha20-Poly1305 IETF over the envelope, the header as associated data.
#include "vw/net/datagram.hpp"

#include <sodium.h>

#include <cstdio>
#include <cstdlib>
#include <cstring>

#include "sodium_init.hpp"

namespace vw::net {

static_assert(crypto_aead_chacha20poly1305_ietf_KEYBYTES == 32);
static_assert(crypto_aead_chacha20poly1305_ietf_NPUBBYTES == 12);
static_assert(crypto_aead_chacha20poly1305_ietf_ABYTES == kDatagramTagBytes);

// sodium_init is itself idempotent, but a function-local static makes the once-only call
// thread-safe without relying on that; failure is an unusable environment, not a runtime error.
void ensure_sodium() {
  static const bool ready = [] {
    if (sodium_init() < 0) {
      std::fputs("vw::net: sodium_init failed\n", stderr);
      std::abort();
    }
    return true;
  }();
  (void)ready;
}

namespace {

void put_u64_le(std::uint8_t* out, std::uint64_t v) {
  for (int i = 0; i < 8; ++i) out[i] = static_cast<std::uint8_t>(v >> (8 * i));
}
std::uint64_t get_u64_le(const std::uint8_t* in) {
  std::uint64_t v = 0;
  for (int i = 0; i < 8; ++i) v |= std::uint64_t{in[i]} << (8 * i);
  return v;
}

// Nonce: sequence (u64 LE) ++ direction (u32 LE). Unique per key while each direction's
// sequence numbers are never reused.
std::array<std::uint8_t, 12> make_nonce(Direction d, std::uint64_t sequence) {
  std::array<std::uint8_t, 12> n{};
  put_u64_le(n.data(), sequence);
  n[8] = static_cast<std::uint8_t>(d);
  return n;
}

std::unexpected<DatagramError> fault(DatagramFault f, std::string message) {
  return std::unexpected(DatagramError{f, std::move(message)});
}

}  // namespace

const char* fault_name(DatagramFault f) {
  switch (f) {
    case DatagramFault::TooShort:
      return "too short";
    case DatagramFault::TooLong:
      return "too long";
    case DatagramFault::BadMagic:
      return "bad magic";
    case DatagramFault::BadVersion:
      return "bad version";
    case DatagramFault::WrongDirection:
      return "wrong direction";
    case DatagramFault::BadTag:
      return "bad tag";
    case DatagramFault::Replayed:
      return "replayed";
    case DatagramFault::TooOld:
      return "too old";
    case DatagramFault::TooFarAhead:
      return "too far ahead";
  }
  return "unknown";
}

SessionKey SessionKey::random() {
  ensure_sodium();
  SessionKey k;
  randombytes_buf(k.bytes.data(), k.bytes.size());
  return k;
}

Result<SessionKey> SessionKey::from_bytes(std::span<const std::uint8_t> bytes) {
  if (bytes.size() != 32) {
    return fail("session key: " + std::to_string(bytes.size()) + " bytes, expected 32");
  }
  SessionKey k;
  std::memcpy(k.bytes.data(), bytes.data(), 32);
  return k;
}

// ---- Replay window ----------------------------------------------------------------------------

ReplayWindow::Verdict ReplayWindow::check(std::uint64_t s) const {
  // Each side counts from 0 and loses few datagrams in a row: a long jump is not the peer's.
  if (s > (any_ ? newest_ : 0) && s - (any_ ? newest_ : 0) > kMaxJump) return Verdict::TooFarAhead;
  if (!any_ || s > newest_) return Verdict::Fresh;
  if (newest_ - s >= kSize) return Verdict::TooOld;
  const std::uint64_t bit = s % kSize;
  return (bits_[bit / 64] >> (bit % 64)) & 1u ? Verdict::Replayed : Verdict::Fresh;
}

void ReplayWindow::mark(std::uint64_t s) {
  if (!any_) {
    any_ = true;
    newest_ = s;
    bits_.fill(0);
  } else if (s > newest_) {
    // Clear the slots the window slides over: they now stand for the numbers newest+1 .. s.
    if (s - newest_ >= kSize) {
      bits_.fill(0);
    } else {
      for (std::uint64_t k = newest_ + 1; k <= s; ++k) {
        const std::uint64_t bit = k % kSize;
        bits_[bit / 64] &= ~(std::uint64_t{1} << (bit % 64));
      }
    }
    newest_ = s;
  } else if (newest_ - s >= kSize) {
    return;  // too old to record
  }
  const std::uint64_t bit = s % kSize;
  bits_[bit / 64] |= std::uint64_t{1} << (bit % 64);
}

ReplayWindow::Verdict ReplayWindow::accept(std::uint64_t s) {
  const Verdict v = check(s);
  if (v == Verdict::Fresh) mark(s);
  return v;
}

// ---- Seal / open ------------------------------------------------------------------------------

Result<std::vector<std::uint8_t>> seal(const SessionKey& key, Direction direction,
                                       std::uint64_t client_id, std::uint64_t sequence,
                                       std::span<const std::uint8_t> payload) {
  if (payload.size() > kMaxDatagramPayload) {
    return fail("datagram: payload of " + std::to_string(payload.size()) +
                " bytes, more than the limit of " + std::to_string(kMaxDatagramPayload));
  }
  ensure_sodium();
  std::vector<std::uint8_t> out(kDatagramHeaderBytes + payload.size() + kDatagramTagBytes);
  out[0] = kDatagramMagic0;
  out[1] = kDatagramMagic1;
  out[2] = kDatagramVersion;
  out[3] = static_cast<std::uint8_t>(direction);
  put_u64_le(out.data() + 4, client_id);
  put_u64_le(out.data() + 12, sequence);
  const auto nonce = make_nonce(direction, sequence);
  unsigned long long clen = 0;
  crypto_aead_chacha20poly1305_ietf_encrypt(
      out.data() + kDatagramHeaderBytes, &clen, payload.data(), payload.size(), out.data(),
      kDatagramHeaderBytes, nullptr, nonce.data(), key.bytes.data());
  return out;
}

DatagramResult<DatagramHeader> peek_header(std::span<const std::uint8_t> d) {
  if (d.size() > kMaxDatagramBytes) {
    return fault(DatagramFault::TooLong, "datagram: " + std::to_string(d.size()) +
                                             " bytes, more than " +
                                             std::to_string(kMaxDatagramBytes));
  }
  if (d.size() < kDatagramHeaderBytes + kDatagramTagBytes) {
    return fault(DatagramFault::TooShort, "datagram: " + std::to_string(d.size()) +
                                              " bytes, shorter than header and tag (36)");
  }
  if (d[0] != kDatagramMagic0 || d[1] != kDatagramMagic1) {
    return fault(DatagramFault::BadMagic, "datagram: bad magic (not a vw datagram)");
  }
  if (d[2] != kDatagramVersion) {
    return fault(DatagramFault::BadVersion, "datagram: version " + std::to_string(d[2]) +
                                                ", expected " + std::to_string(kDatagramVersion));
  }
  if (d[3] > 1) {
    return fault(DatagramFault::WrongDirection,
                 "datagram: direction byte " + std::to_string(d[3]) + " is neither 0 nor 1");
  }
  return DatagramHeader{d[2], static_cast<Direction>(d[3]), get_u64_le(d.data() + 4),
                        get_u64_le(d.data() + 12)};
}

DatagramResult<std::uint64_t> peek_client_id(std::span<const std::uint8_t> d) {
  auto h = peek_header(d);
  if (!h) return std::unexpected(h.error());
  return h->client_id;
}

DatagramResult<OpenedDatagram> open(const SessionKey& key, Direction expected,
                                    std::span<const std::uint8_t> d, ReplayWindow* window) {
  auto h = peek_header(d);
  if (!h) return std::unexpected(h.error());
  if (h->direction != expected) {
    return fault(DatagramFault::WrongDirection,
                 "datagram: sent in the other direction (reflected?)");
  }
  if (window != nullptr) {
    switch (window->check(h->sequence)) {
      case ReplayWindow::Verdict::Fresh:
        break;
      case ReplayWindow::Verdict::Replayed:
        return fault(DatagramFault::Replayed,
                     "datagram: sequence " + std::to_string(h->sequence) + " already received");
      case ReplayWindow::Verdict::TooOld:
        return fault(DatagramFault::TooOld, "datagram: sequence " + std::to_string(h->sequence) +
                                                " is older than the replay window");
      case ReplayWindow::Verdict::TooFarAhead:
        return fault(DatagramFault::TooFarAhead,
                     "datagram: sequence " + std::to_string(h->sequence) + " is more than " +
                         std::to_string(ReplayWindow::kMaxJump) + " ahead of the newest");
    }
  }
  ensure_sodium();
  const std::size_t clen = d.size() - kDatagramHeaderBytes;
  OpenedDatagram out{*h, std::vector<std::uint8_t>(clen - kDatagramTagBytes)};
  const auto nonce = make_nonce(h->direction, h->sequence);
  unsigned long long mlen = 0;
  if (crypto_aead_chacha20poly1305_ietf_decrypt(
          out.payload.data(), &mlen, nullptr, d.data() + kDatagramHeaderBytes, clen, d.data(),
          kDatagramHeaderBytes, nonce.data(), key.bytes.data()) != 0) {
    return fault(DatagramFault::BadTag,
                 "datagram: authentication failed (spoofed, corrupted or another session's key)");
  }
  if (window != nullptr) window->mark(h->sequence);
  return out;
}

}  // namespace vw::net
