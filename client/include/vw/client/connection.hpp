#pragma once
// The thin transport around a ClientSession (session.hpp): one TCP socket and one UDP socket on
// Asio, nothing else. Asio stays in connection.cpp; this header is plain C++.
//
//   // one client, its own I/O, blocking calls with bounded waits
//   auto c = vw::client::Connection::connect({"127.0.0.1", 7777}, {.name = "alice"});
//   if (!c) die(c.error().message);        // "cannot connect to ...: Connection refused", or
//                                          // "server error BadVersion: ...", or a timeout
//   (*c)->poll(100ms);                     // runs I/O and timers for 100 ms
//   auto poses = (*c)->session().poses_at(vw::client::Connection::now_us());
//
//   // many clients on one shared context (bots): everything runs in the context's handlers
//   vw::client::IoContext io;
//   vw::client::Connection bot(io, addr, options, cache);
//   bot.set_on_tick([](vw::client::Connection& c, std::int64_t now) { ... });
//   bot.start();
//   io.run_for(20s);

#include <chrono>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "vw/client/session.hpp"
#include "vw/geometry/types.hpp"

namespace vw::client {

struct ServerAddress {
  std::string host = "127.0.0.1";
  std::uint16_t port = 7777;
  // "HOST:PORT" or "HOST" (port 7777); the error names `flag`.
  static Result<ServerAddress> parse(const std::string& text, const std::string& flag = "--server");
  // "HOST:PORT,HOST:PORT,..." (at least one; each as parse()), e.g. a --directory flag.
  static Result<std::vector<ServerAddress>> parse_list(const std::string& text,
                                                       const std::string& flag);
  std::string str() const { return host + ":" + std::to_string(port); }
};

// One asio::io_context, run by whoever owns it (one thread).
class IoContext {
 public:
  IoContext();
  ~IoContext();
  IoContext(const IoContext&) = delete;
  IoContext& operator=(const IoContext&) = delete;
  // Runs handlers for at most `d` (returns earlier only when stop() is called).
  void run_for(std::chrono::milliseconds d);
  void poll();  // ready handlers only
  void stop();

  struct Impl;
  Impl& impl() { return *impl_; }

 private:
  std::unique_ptr<Impl> impl_;
};

class Connection {
 public:
  // A connection with its own context: connects, completes the handshake and the mesh download,
  // and returns once Streaming, or the reason it could not (within options.handshake_timeout_us).
  static Result<std::unique_ptr<Connection>> connect(const ServerAddress& server,
                                                     ClientOptions options,
                                                     std::shared_ptr<MeshCache> cache = nullptr);

  // On a shared context; nothing happens until start().
  Connection(IoContext& io, ServerAddress server, ClientOptions options,
             std::shared_ptr<MeshCache> cache = nullptr);
  ~Connection();  // closes without Bye if still open
  Connection(const Connection&) = delete;
  Connection& operator=(const Connection&) = delete;

  void start();
  // Runs the context this connection was made with for `d` (own or shared).
  void poll(std::chrono::milliseconds d);
  template <class Pred>
  bool poll_until(Pred pred, std::chrono::milliseconds timeout) {
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    while (!pred()) {
      if (std::chrono::steady_clock::now() >= deadline) return false;
      poll(std::chrono::milliseconds(5));
    }
    return true;
  }
  // Bye, flushes it (at most 500 ms of handlers later), closes both sockets.
  void close(const std::string& reason = "client closing");
  bool closed() const;  // the session ended and the sockets are closed

  // The session shown: after a Redirect (docs/PROTOCOL.md, "Redirect") the connection opens a
  // second session to the new server with the Redirect's token, feeds it the same head and
  // hands, and switches to it once it streams and its interpolation buffer covers the render
  // time; then the old session says Bye. Until then the old one is shown, so nothing stops.
  ClientSession& session();
  const ClientSession& session() const;
  const ServerAddress& server() const { return server_; }
  std::uint64_t redirects_followed() const { return redirects_; }
  // Why the last Redirect could not be followed (the new server refused or did not answer);
  // empty when none failed.
  const std::string& redirect_failure() const { return redirect_failure_; }
  // Region servers' HTTP addresses, any of which answers GET /directory (docs/PROTOCOL.md §4a):
  // when the shown session ends without our close() or a Redirect (its server died, a standby
  // took the region over), the connection asks them every 250 ms, for at most 30 s, where its
  // region is served now (the region it learnt from the directory when it began streaming, or
  // the entry naming the lost server's address) and connects there as a new client (a new
  // avatar at the new server's spawn; the same options, on_tick and pose source). Empty: off.
  void set_directory(std::vector<ServerAddress> http_servers);
  // Reconnections through the directory that reached Streaming, and why the last lookup gave up
  // (empty: none).
  std::uint64_t directory_reconnects() const { return directory_reconnects_; }
  const std::string& directory_failure() const { return directory_failure_; }
  // With a directory: the shown session's sockets closed without our close() and the lookup has
  // not given up (a new session may be connecting); closed() and this: still to come back.
  bool finding_region() const;
  // The region (or whole world) the directory lists for this connection's server; empty until
  // learnt.
  const std::string& region_name() const { return region_; }

  // Called on the context's thread at the session's input rate, before inputs are sent: bots
  // update their pose source or send commands here.
  void set_on_tick(std::function<void(Connection&, std::int64_t now_us)> fn);

  // The local steady clock in microseconds: the time every session call is given.
  static std::int64_t now_us();

  struct Impl;

 private:
  void follow_redirect(std::int64_t now_us);  // on the context's thread, from each tick
  void learn_region();                        // once streaming: our server's directory name
  void lost();                                // the shown session's sockets closed
  void look_up(std::int64_t deadline_us, std::string lost_address);
  void ask_directory(std::function<void(const std::string& json)> answer);

  std::unique_ptr<IoContext> own_io_;  // destroyed after impl_
  IoContext* io_ = nullptr;
  ServerAddress server_;
  std::shared_ptr<MeshCache> cache_;
  std::shared_ptr<Impl> impl_;
  std::shared_ptr<Impl> next_;  // following a Redirect, not yet shown
  std::string followed_token_;  // the Redirect (by its one-time token) already followed
  std::uint64_t redirects_ = 0;
  std::string redirect_failure_;
  std::vector<ServerAddress> directory_;
  std::string region_, directory_failure_;
  std::uint64_t directory_reconnects_ = 0;
  bool closing_ = false, asking_ = false, reconnecting_ = false;
  std::string auth_token_;               // the options' own (a Redirect's token is one-time)
  std::int64_t next_learn_us_ = 0;       // when to ask the directory for our region again
  std::int64_t lookup_deadline_us_ = 0;  // a lost connection's lookups give up then (0: none)
  std::shared_ptr<bool> alive_ = std::make_shared<bool>(true);  // false once destroyed
};

}  // namespace vw::client
