#pragma once
// Connect tokens (netcode.io's model; docs/PROTOCOL.md, section 4). An application's backend,
// holding the AuthKey it shares with its servers, mints a token for one user, one server address
// and a few minutes; the client holds the whole token, the server only ever sees its private
// part (Hello.auth_token), sealed with the AuthKey by XChaCha20-Poly1305, and takes the session's
// two keys out of it. Keys never travel in the clear; a server holds a key, not a user database.
// Pure: times are Unix seconds passed in.
//
//   auto key = vw::net::AuthKey::random();                               // vwtoken --new-key
//   auto token = vw::net::mint_token(key, "alice", "127.0.0.1:7777", now, 300);
//   std::string text = vw::net::encode_token(*token);                    // to the client
//   auto held = vw::net::decode_token(text);                             // client side
//   // Hello.auth_token = vw::net::private_text(*held); keys: held->client_keys()
//   auto claims = vw::net::open_token(key, hello_auth_token, now, {"127.0.0.1:7777"});

#include <array>
#include <cstddef>
#include <cstdint>
#include <expected>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "vw/geometry/types.hpp"
#include "vw/net/channel.hpp"

namespace vw::net {

inline constexpr std::size_t kAuthKeyBytes = 32;
inline constexpr std::size_t kTokenIdBytes = 16;
inline constexpr std::size_t kMaxTokenServerBytes = 255;  // "HOST:PORT"
inline constexpr std::size_t kMaxTokenUserBytes = 64;
inline constexpr std::uint64_t kMaxTokenTtl = 24 * 3600;  // s
// An open region server's one-time arrival ticket (Redirect.token, then Hello.auth_token): it
// admits nobody (the server is open), it only places a handed-over avatar where it crossed.
inline constexpr std::string_view kArrivalTicketPrefix = "vwh1.";

// The key a backend and its servers share (a file of 64 hex digits, vwtoken --new-key).
struct AuthKey {
  std::array<std::uint8_t, kAuthKeyBytes> bytes{};
  static AuthKey random();
  static Result<AuthKey> from_hex(std::string_view hex);  // 64 hex digits, whitespace around
  static Result<AuthKey> load(const std::string& path);   // errors name the file and the fix
  std::string hex() const;
  // Writes the hex key to a new file, readable by its owner only; refuses to overwrite.
  Result<void> save_new(const std::string& path) const;
};

// What the token says, inside and out.
struct TokenClaims {
  std::array<std::uint8_t, kTokenIdBytes> token_id{};  // random: each token is used once
  std::uint64_t client_id = 0;                         // random, nonzero: Welcome.client_id
  std::uint64_t created_unix = 0, expires_unix = 0;
  std::string server;  // the one address it is good for, "HOST:PORT"
  std::string user;    // the backend's name for the user (the client's name on this server)
  SessionKey client_to_server, server_to_client;
};

// The whole token, as the client holds it: the claims in the clear (they are the client's own)
// and the private part the server opens.
struct ConnectToken {
  TokenClaims claims;
  std::vector<std::uint8_t> private_part;  // nonce (24) ++ sealed claims ++ tag (16)
  SessionKeys client_keys() const { return {claims.client_to_server, claims.server_to_client}; }
};

// client_id 0: a random one (a region's handoff token keeps the client's id across servers).
Result<ConnectToken> mint_token(const AuthKey& key, std::string_view user, std::string_view server,
                                std::uint64_t now_unix, std::uint64_t ttl_seconds,
                                std::uint64_t client_id = 0);
// Text for a command line or a web page: "vwt1." ++ base64url (no padding) of the token.
std::string encode_token(const ConnectToken& token);
Result<ConnectToken> decode_token(std::string_view text);
// Hello.auth_token: base64url (no padding) of the private part.
std::string private_text(const ConnectToken& token);

enum class TokenFault : std::uint8_t {
  Missing,      // no token, and the server is closed
  Malformed,    // not base64url, or the wrong size
  Forged,       // does not open with this server's key (forged, changed, another backend's)
  Expired,      // expires_unix <= now
  WrongServer,  // minted for another address
  Replayed,     // this token was already used (the server's check, not open_token's)
};
struct TokenError {
  TokenFault fault;
  std::string message;
};
const char* fault_name(TokenFault f);

// The server's check of Hello.auth_token: opens the private part with `key`, then checks expiry
// and that `servers` (the addresses this server answers to) holds the token's server.
std::expected<TokenClaims, TokenError> open_token(const AuthKey& key, std::string_view text,
                                                  std::uint64_t now_unix,
                                                  std::span<const std::string> servers);

}  // namespace vw::net
