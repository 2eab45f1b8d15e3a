#pragma once
// The one layer that touches sockets (Asio lives in network.cpp only): a TCP acceptor, one UDP
// socket and the signal set, on one io thread. It frames TCP streams (FrameReader), enforces the
// transport budgets (bytes and frames per second, frame size, send queue size, write stalls) and
// moves bytes: inbound as NetEvents into the Inbox, outbound from the Transport the tick writes
// to, handed over once per tick by flush(). Optionally a small HTTP/1.1 listener on the same io
// thread for GET /metrics and GET /healthz (http.hpp parses and answers; it only moves bytes).

#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>

#include "vw/geometry/types.hpp"
#include "vw/server/config.hpp"
#include "vw/server/events.hpp"
#include "vw/server/http.hpp"

namespace vw::server {

struct NetworkCounters {
  std::atomic<std::uint64_t> bytes_in{0}, bytes_out{0};
  std::atomic<std::uint64_t> accepted{0}, refused{0};     // refused: over the connection cap
  std::atomic<std::uint64_t> datagrams_dropped_inbox{0};  // the inbox was full
  std::atomic<std::uint64_t> datagrams_oversize{0};
  std::atomic<std::uint64_t> datagrams_send_failed{0};
  std::atomic<std::uint64_t> slow_clients{0};   // send queue overflowed or a write stalled
  std::atomic<std::uint64_t> datagrams_out{0};  // sent
  // The HTTP listener (/metrics, /healthz): never counted in bytes_in/out.
  std::atomic<std::uint64_t> http_requests{0};  // responses written, any status
  std::atomic<std::uint64_t> http_refused{0};   // over http::kMaxConnections at once
};

class Network {
 public:
  // Binds the TCP acceptor and (unless TCP-only) the UDP socket; errors name the address and
  // port. `on_signal` runs on the io thread when SIGINT or SIGTERM arrives (if handle_signals).
  static Result<std::unique_ptr<Network>> open(const ServerConfig& config, Inbox& inbox,
                                               bool handle_signals,
                                               std::function<void(int)> on_signal);
  virtual ~Network() = default;

  virtual std::uint16_t tcp_port() const = 0;
  virtual std::uint16_t udp_port() const = 0;  // 0 when TCP-only
  // The HTTP listener (config.http_port): 0 when off. Its handlers run on the io thread and must
  // not wait on the tick; set them before start().
  virtual std::uint16_t http_port() const = 0;
  virtual void set_http_handlers(http::Handlers handlers) = 0;
  // The most a connection may have queued before it counts as a reader that does not read.
  virtual void set_reliable_queue_bound(std::size_t bytes) = 0;
  virtual void start() = 0;  // the io thread
  // The tick thread's side: collects until flush() hands everything to the io thread.
  virtual Transport& transport() = 0;
  virtual void flush() = 0;
  // Stops accepting and reading, lets queued writes finish (at most `grace_seconds`), then stops
  // the io thread and joins it.
  virtual void shutdown(double grace_seconds) = 0;
  virtual const NetworkCounters& counters() const = 0;
  virtual std::size_t connection_count() const = 0;
};

}  // namespace vw::server
