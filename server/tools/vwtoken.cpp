// vwtoken: what an application's backend does for its users, on the command line: make the key
// it shares with its servers, and mint connect tokens (docs/OPERATIONS.md, "A closed server").
//
//   vwtoken --new-key world.key
//   vwtoken --key world.key --user alice --server 127.0.0.1:7777 [--ttl 300]   # prints a token
#include <chrono>
#include <cstdio>
#include <string>

#include <CLI/CLI.hpp>

#include "vw/net/token.hpp"

int main(int argc, char** argv) {
  CLI::App app{"vwtoken: makes a server key and mints connect tokens (a backend's job)", "vwtoken"};
  std::string new_key, key_file, user, server;
  std::uint64_t ttl = 300;
  auto* nk = app.add_option("--new-key", new_key,
                            "Write a new random key to FILE (64 hex digits, mode 0600; never "
                            "overwrites) and exit");
  auto* k = app.add_option("--key", key_file, "The key file shared with the servers")
                ->check(CLI::ExistingFile)
                ->excludes(nk);
  app.add_option("--user", user, "The user the token is for (1 to 64 bytes)")->needs(k);
  app.add_option("--server", server, "HOST:PORT of the one server the token is good for")->needs(k);
  app.add_option("--ttl", ttl, "Seconds the token stays valid")
      ->check(CLI::Range(std::uint64_t{1}, vw::net::kMaxTokenTtl))
      ->capture_default_str();
  CLI11_PARSE(app, argc, argv);

  if (!new_key.empty()) {
    if (auto ok = vw::net::AuthKey::random().save_new(new_key); !ok) {
      std::fprintf(stderr, "vwtoken: %s\n", ok.error().message.c_str());
      return 1;
    }
    std::fprintf(stderr, "vwtoken: wrote a new key to %s (keep it secret: it admits anyone)\n",
                 new_key.c_str());
    return 0;
  }
  if (key_file.empty() || user.empty() || server.empty()) {
    std::fprintf(stderr,
                 "vwtoken: give --new-key FILE, or --key FILE --user NAME --server HOST:PORT\n"
                 "Run with --help for usage.\n");
    return 2;
  }
  auto key = vw::net::AuthKey::load(key_file);
  if (!key) {
    std::fprintf(stderr, "vwtoken: %s\n", key.error().message.c_str());
    return 1;
  }
  const auto now =
      static_cast<std::uint64_t>(std::chrono::duration_cast<std::chrono::seconds>(
                                     std::chrono::system_clock::now().time_since_epoch())
                                     .count());
  auto token = vw::net::mint_token(*key, user, server, now, ttl);
  if (!token) {
    std::fprintf(stderr, "vwtoken: %s\n", token.error().message.c_str());
    return 2;
  }
  std::printf("%s\n", vw::net::encode_token(*token).c_str());
  return 0;
}
