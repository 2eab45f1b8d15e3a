#pragma once
// What passes between the network thread and the tick thread, with no Asio in sight: events
// from the sockets (queued in the Inbox, drained at the start of each tick) and the Transport the
// tick writes to (handed to the network thread once per tick).

#include <array>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "vw/net/address.hpp"
#include "vw/schema/vw_generated.h"

namespace vw::server {

using ConnId = std::uint32_t;  // a TCP connection, never reused while the server runs
// Bytes on their way out, shared so that one Meshes frame can go to many clients uncopied.
using SharedBytes = std::shared_ptr<const std::vector<std::uint8_t>>;
inline SharedBytes share(std::vector<std::uint8_t> bytes) {
  return std::make_shared<const std::vector<std::uint8_t>>(std::move(bytes));
}

using UdpEndpoint = net::Address;

struct NetEvent {
  enum class Kind : std::uint8_t {
    Connected,  // conn accepted
    Frame,      // conn sent one complete frame (bytes: the envelope, not yet verified)
    Datagram,   // a UDP datagram from `from` (bytes: as received, not yet opened)
    Violation,  // conn broke a transport limit (code, reason); it is no longer read
    Closed,     // conn is gone (peer closed, error, or the send queue overflowed)
  };
  Kind kind = Kind::Frame;
  ConnId conn = 0;
  UdpEndpoint from;  // Datagram: its source
  std::vector<std::uint8_t> bytes;
  proto::ErrorCode code = proto::ErrorCode::None;
  std::string reason;
  // Frame, Datagram: when it arrived, in seconds on the clock of the `now` handed to
  // ServerCore::handle (the pump converts the network thread's stamp); < 0: unknown, use now.
  double received_at = -1;
  // Connected: the bytes queued for conn and not yet written, kept current by the network
  // thread; the tick paces bulk sends (meshes) by it. May be null (tests): read as 0.
  std::shared_ptr<const std::atomic<std::size_t>> backlog;
  // Connected: the connection cannot be paired with a UDP stream (a browser's WebSocket), so its
  // session is TCP only whatever its Hello asks.
  bool frames_only = false;
};

// The tick's way out. Called on the tick thread only; nothing is sent until the owner flushes.
class Transport {
 public:
  virtual ~Transport() = default;
  // One framed message, reliable and in order.
  virtual void send_frame(ConnId conn, SharedBytes framed) = 0;
  // A TCP-only client's snapshot frames. Queued in order like send_frame (sealed frames are
  // numbered, so none may be replaced); the core skips a tick's snapshot while the backlog is high.
  virtual void send_snapshot(ConnId conn, SharedBytes framed) = 0;
  virtual void send_datagram(const UdpEndpoint& to, std::vector<std::uint8_t> datagram) = 0;
  // Closes after writing what was queued before (so an Error or Bye arrives first).
  virtual void close(ConnId conn) = 0;
  // conn's Hello was accepted: it leaves the handshake pool (and its per-address count).
  virtual void admit(ConnId) {}
};

// Events from the network thread to the tick thread: a mutexed vector swapped once per tick.
// Frames are bounded per connection by the network layer's rate limits; datagrams (which
// anyone can send) by a cap on how many wait at once, beyond which they are dropped and counted.
class Inbox {
 public:
  explicit Inbox(std::size_t max_datagrams = 4096) : max_datagrams_(max_datagrams) {}

  // False when the event was dropped (datagram cap reached).
  bool push(NetEvent&& e) {
    {
      std::lock_guard lock(mutex_);
      if (e.kind == NetEvent::Kind::Datagram) {
        if (datagrams_ >= max_datagrams_) return false;
        ++datagrams_;
      }
      events_.push_back(std::move(e));
    }
    return true;
  }
  // Swaps the waiting events into `out` (cleared first).
  void drain(std::vector<NetEvent>& out) {
    out.clear();
    std::lock_guard lock(mutex_);
    events_.swap(out);
    datagrams_ = 0;
  }
  void request_stop() {
    {
      std::lock_guard lock(mutex_);
      stop_ = true;
    }
    wake_.notify_all();
  }
  bool stop_requested() {
    std::lock_guard lock(mutex_);
    return stop_;
  }
  // Sleeps until `deadline` or a stop request; true when stopping.
  bool wait_until(std::chrono::steady_clock::time_point deadline) {
    std::unique_lock lock(mutex_);
    return wake_.wait_until(lock, deadline, [this] { return stop_; });
  }

 private:
  std::mutex mutex_;
  std::condition_variable wake_;
  std::vector<NetEvent> events_;
  std::size_t datagrams_ = 0;
  std::size_t max_datagrams_;
  bool stop_ = false;
};

}  // namespace vw::server
