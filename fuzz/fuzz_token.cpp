// Connect tokens (token.hpp): the server's open_token on the input as Hello.auth_token text and as
// the private part's bytes, and the client's decode_token on the input as token text. Nothing the
// input holds may open without the key; a token minted here must open back to its claims.
#include <cstdint>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "fuzz_input.hpp"
#include "vw/net/token.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace vw::net;
  AuthKey key;
  const auto k = vwfuzz::fuzz_key();
  std::copy(k.begin(), k.end(), key.bytes.begin());
  const std::vector<std::string> servers{"127.0.0.1:7777"};
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  (void)open_token(key, text, 1'800'000'000, servers);
  ConnectToken raw;
  raw.private_part.assign(data, data + size);
  (void)open_token(key, private_text(raw), 1'800'000'000, servers);
  if (auto held = decode_token(text)) {
    (void)open_token(key, private_text(*held), 1'800'000'000, servers);
    (void)encode_token(*held);
  }
  // The input as a user name: minting and opening agree whenever minting accepts it.
  const std::string user(text.substr(0, 80));
  if (auto t = mint_token(key, user, servers[0], 1'800'000'000, 60)) {
    auto back = decode_token(encode_token(*t));
    if (!back) __builtin_trap();
    auto c = open_token(key, private_text(*back), 1'800'000'000, servers);
    if (!c || c->user != user || c->client_id != t->claims.client_id) __builtin_trap();
  }
  return 0;
}
