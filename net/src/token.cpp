// Connect tokens: claims sealed with the backend's key by XChaCha20-Poly1305 (libsodium).
#include "vw/net/token.hpp"

#include <fcntl.h>
#include <sodium.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cctype>
#include <cerrno>
#include <cstring>
#include <fstream>
#include <optional>
#include <sstream>

#include "sodium_init.hpp"

namespace vw::net {

static_assert(crypto_aead_xchacha20poly1305_ietf_KEYBYTES == kAuthKeyBytes);
static_assert(crypto_aead_xchacha20poly1305_ietf_NPUBBYTES == 24);
static_assert(crypto_aead_xchacha20poly1305_ietf_ABYTES == 16);

namespace {

constexpr std::string_view kTextPrefix = "vwt1.";
constexpr std::string_view kPublicMagic = "VWT1";
constexpr std::uint8_t kPrivateVersion = 1;
// Binds the sealed part to its purpose: it opens as nothing but a version 1 connect token.
constexpr std::string_view kAssociated = "vworld connect token v1";
constexpr std::size_t kNonceBytes = 24, kTagBytes = 16;

struct Writer {
  std::vector<std::uint8_t> out;
  void u8(std::uint8_t v) { out.push_back(v); }
  void u16(std::uint16_t v) {
    for (int i = 0; i < 2; ++i) out.push_back(static_cast<std::uint8_t>(v >> (8 * i)));
  }
  void u64(std::uint64_t v) {
    for (int i = 0; i < 8; ++i) out.push_back(static_cast<std::uint8_t>(v >> (8 * i)));
  }
  void bytes(std::span<const std::uint8_t> b) { out.insert(out.end(), b.begin(), b.end()); }
  void str(std::string_view s) {  // callers bound s to 255 bytes
    u8(static_cast<std::uint8_t>(s.size()));
    out.insert(out.end(), s.begin(), s.end());
  }
};

struct Reader {
  std::span<const std::uint8_t> in;
  std::size_t at = 0;
  bool ok = true;
  bool need(std::size_t n) {
    if (!ok || in.size() - at < n) ok = false;
    return ok;
  }
  std::uint8_t u8() { return need(1) ? in[at++] : 0; }
  std::uint16_t u16() {
    if (!need(2)) return 0;
    std::uint16_t v = static_cast<std::uint16_t>(in[at] | (in[at + 1] << 8));
    at += 2;
    return v;
  }
  std::uint64_t u64() {
    if (!need(8)) return 0;
    std::uint64_t v = 0;
    for (int i = 0; i < 8; ++i) v |= std::uint64_t{in[at + i]} << (8 * i);
    at += 8;
    return v;
  }
  template <std::size_t N>
  void fixed(std::array<std::uint8_t, N>& a) {
    if (!need(N)) return;
    std::memcpy(a.data(), in.data() + at, N);
    at += N;
  }
  std::string str() {
    const std::size_t n = u8();
    if (!need(n)) return {};
    std::string s(reinterpret_cast<const char*>(in.data() + at), n);
    at += n;
    return s;
  }
  std::span<const std::uint8_t> rest(std::size_t n) {
    if (!need(n)) return {};
    auto s = in.subspan(at, n);
    at += n;
    return s;
  }
  bool done() const { return ok && at == in.size(); }
};

void write_claims(Writer& w, const TokenClaims& c) {
  w.u64(c.client_id);
  w.u64(c.created_unix);
  w.u64(c.expires_unix);
  w.str(c.server);
  w.str(c.user);
  w.bytes(c.client_to_server.bytes);
  w.bytes(c.server_to_client.bytes);
}

void read_claims(Reader& r, TokenClaims& c) {
  c.client_id = r.u64();
  c.created_unix = r.u64();
  c.expires_unix = r.u64();
  c.server = r.str();
  c.user = r.str();
  r.fixed(c.client_to_server.bytes);
  r.fixed(c.server_to_client.bytes);
}

std::string to_base64url(std::span<const std::uint8_t> b) {
  const int variant = sodium_base64_VARIANT_URLSAFE_NO_PADDING;
  std::string out(sodium_base64_encoded_len(b.size(), variant), '\0');
  sodium_bin2base64(out.data(), out.size(), b.data(), b.size(), variant);
  out.resize(std::strlen(out.c_str()));
  return out;
}

std::optional<std::vector<std::uint8_t>> from_base64url(std::string_view text) {
  std::vector<std::uint8_t> out(text.size() * 3 / 4 + 3);
  std::size_t n = 0;
  const char* end = nullptr;
  if (sodium_base642bin(out.data(), out.size(), text.data(), text.size(), nullptr, &n, &end,
                        sodium_base64_VARIANT_URLSAFE_NO_PADDING) != 0 ||
      end != text.data() + text.size()) {
    return std::nullopt;
  }
  out.resize(n);
  return out;
}

std::unexpected<TokenError> refuse(TokenFault f, std::string message) {
  return std::unexpected(TokenError{f, std::move(message)});
}

}  // namespace

const char* fault_name(TokenFault f) {
  switch (f) {
    case TokenFault::Missing:
      return "missing";
    case TokenFault::Malformed:
      return "malformed";
    case TokenFault::Forged:
      return "forged";
    case TokenFault::Expired:
      return "expired";
    case TokenFault::WrongServer:
      return "wrong server";
    case TokenFault::Replayed:
      return "replayed";
  }
  return "unknown";
}

// ---- Keys ---------------------------------------------------------------------------------------

AuthKey AuthKey::random() {
  ensure_sodium();
  AuthKey k;
  crypto_aead_xchacha20poly1305_ietf_keygen(k.bytes.data());
  return k;
}

Result<AuthKey> AuthKey::from_hex(std::string_view hex) {
  while (!hex.empty() && std::isspace(static_cast<unsigned char>(hex.front())))
    hex.remove_prefix(1);
  while (!hex.empty() && std::isspace(static_cast<unsigned char>(hex.back()))) hex.remove_suffix(1);
  AuthKey k;
  std::size_t n = 0;
  const char* end = nullptr;
  if (hex.size() != 2 * kAuthKeyBytes ||
      sodium_hex2bin(k.bytes.data(), k.bytes.size(), hex.data(), hex.size(), nullptr, &n, &end) !=
          0 ||
      n != kAuthKeyBytes) {
    return fail("an auth key is 64 hex digits (32 bytes); this has " + std::to_string(hex.size()) +
                " characters");
  }
  return k;
}

std::string AuthKey::hex() const {
  std::string out(2 * kAuthKeyBytes + 1, '\0');
  sodium_bin2hex(out.data(), out.size(), bytes.data(), bytes.size());
  out.pop_back();
  return out;
}

Result<AuthKey> AuthKey::load(const std::string& path) {
  std::ifstream in(path);
  if (!in) {
    return fail("auth key file " + path + ": cannot read it (" + std::strerror(errno) +
                "); make one with `vwtoken --new-key " + path + "`");
  }
  std::stringstream ss;
  ss << in.rdbuf();
  auto k = from_hex(ss.str());
  if (!k) return fail("auth key file " + path + ": " + k.error().message);
  return k;
}

Result<void> AuthKey::save_new(const std::string& path) const {
  const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0600);
  if (fd < 0) {
    return fail("auth key file " + path + ": cannot create it (" + std::strerror(errno) +
                (errno == EEXIST ? "; it is not overwritten: remove it first)" : ")"));
  }
  const std::string text = hex() + "\n";
  const bool ok = ::write(fd, text.data(), text.size()) == static_cast<ssize_t>(text.size());
  const bool closed = ::close(fd) == 0;
  if (!ok || !closed) return fail("auth key file " + path + ": write failed");
  return {};
}

// ---- Tokens -------------------------------------------------------------------------------------

Result<ConnectToken> mint_token(const AuthKey& key, std::string_view user, std::string_view server,
                                std::uint64_t now_unix, std::uint64_t ttl_seconds,
                                std::uint64_t client_id) {
  if (user.empty() || user.size() > kMaxTokenUserBytes) {
    return fail("token user name: 1 to " + std::to_string(kMaxTokenUserBytes) + " bytes");
  }
  if (server.empty() || server.size() > kMaxTokenServerBytes ||
      server.find(':') == std::string_view::npos) {
    return fail("token server: \"HOST:PORT\", at most " + std::to_string(kMaxTokenServerBytes) +
                " bytes");
  }
  if (ttl_seconds == 0 || ttl_seconds > kMaxTokenTtl) {
    return fail("token ttl: 1 to " + std::to_string(kMaxTokenTtl) + " seconds");
  }
  ensure_sodium();
  ConnectToken t;
  TokenClaims& c = t.claims;
  randombytes_buf(c.token_id.data(), c.token_id.size());
  c.client_id = client_id;
  while (c.client_id == 0) randombytes_buf(&c.client_id, sizeof c.client_id);
  c.created_unix = now_unix;
  c.expires_unix = now_unix + ttl_seconds;
  c.server = std::string(server);
  c.user = std::string(user);
  c.client_to_server = SessionKey::random();
  c.server_to_client = SessionKey::random();

  Writer plain;
  plain.u8(kPrivateVersion);
  plain.bytes(c.token_id);
  write_claims(plain, c);
  t.private_part.resize(kNonceBytes + plain.out.size() + kTagBytes);
  randombytes_buf(t.private_part.data(), kNonceBytes);
  unsigned long long clen = 0;
  crypto_aead_xchacha20poly1305_ietf_encrypt(
      t.private_part.data() + kNonceBytes, &clen, plain.out.data(), plain.out.size(),
      reinterpret_cast<const unsigned char*>(kAssociated.data()), kAssociated.size(), nullptr,
      t.private_part.data(), key.bytes.data());
  sodium_memzero(plain.out.data(), plain.out.size());
  return t;
}

std::string encode_token(const ConnectToken& t) {
  Writer w;
  w.bytes(std::span(reinterpret_cast<const std::uint8_t*>(kPublicMagic.data()), 4));
  w.bytes(t.claims.token_id);
  write_claims(w, t.claims);
  w.u16(static_cast<std::uint16_t>(t.private_part.size()));
  w.bytes(t.private_part);
  return std::string(kTextPrefix) + to_base64url(w.out);
}

Result<ConnectToken> decode_token(std::string_view text) {
  while (!text.empty() && std::isspace(static_cast<unsigned char>(text.back()))) {
    text.remove_suffix(1);
  }
  if (!text.starts_with(kTextPrefix)) {
    return fail("connect token: does not start with \"vwt1.\" (mint one with vwtoken)");
  }
  auto bytes = from_base64url(text.substr(kTextPrefix.size()));
  if (!bytes) return fail("connect token: not base64url after \"vwt1.\"");
  Reader r{*bytes};
  const auto magic = r.rest(4);
  if (!r.ok || std::memcmp(magic.data(), kPublicMagic.data(), 4) != 0) {
    return fail("connect token: bad magic");
  }
  ConnectToken t;
  r.fixed(t.claims.token_id);
  read_claims(r, t.claims);
  const std::size_t n = r.u16();
  const auto priv = r.rest(n);
  if (!r.done() || n < kNonceBytes + kTagBytes) return fail("connect token: truncated or too long");
  t.private_part.assign(priv.begin(), priv.end());
  return t;
}

std::string private_text(const ConnectToken& t) {
  return to_base64url(t.private_part);
}

std::expected<TokenClaims, TokenError> open_token(const AuthKey& key, std::string_view text,
                                                  std::uint64_t now_unix,
                                                  std::span<const std::string> servers) {
  if (text.empty()) {
    return refuse(TokenFault::Missing, "this server admits only clients with a connect token");
  }
  auto sealed = from_base64url(text);
  if (!sealed) return refuse(TokenFault::Malformed, "Hello.auth_token is not base64url");
  if (sealed->size() <= kNonceBytes + kTagBytes) {
    return refuse(TokenFault::Malformed, "Hello.auth_token is too short for a connect token");
  }
  ensure_sodium();
  std::vector<std::uint8_t> plain(sealed->size() - kNonceBytes - kTagBytes);
  unsigned long long mlen = 0;
  if (crypto_aead_xchacha20poly1305_ietf_decrypt(
          plain.data(), &mlen, nullptr, sealed->data() + kNonceBytes, sealed->size() - kNonceBytes,
          reinterpret_cast<const unsigned char*>(kAssociated.data()), kAssociated.size(),
          sealed->data(), key.bytes.data()) != 0) {
    return refuse(TokenFault::Forged,
                  "the connect token was not minted with this server's key (forged, changed, or "
                  "from another backend)");
  }
  Reader r{plain};
  TokenClaims c;
  const std::uint8_t version = r.u8();
  r.fixed(c.token_id);
  read_claims(r, c);
  const bool well_formed = r.done() && version == kPrivateVersion && c.client_id != 0;
  sodium_memzero(plain.data(), plain.size());
  if (!well_formed) {
    return refuse(TokenFault::Malformed, "the connect token's sealed part has an unknown layout");
  }
  if (c.expires_unix <= now_unix) {
    return refuse(TokenFault::Expired, "the connect token expired " +
                                           std::to_string(now_unix - c.expires_unix) +
                                           " s ago; ask the backend for a new one");
  }
  bool ours = false;
  for (const std::string& s : servers) ours = ours || s == c.server;
  if (!ours) {
    return refuse(TokenFault::WrongServer,
                  "the connect token is for " + c.server + ", not for this server");
  }
  return c;
}

}  // namespace vw::net
