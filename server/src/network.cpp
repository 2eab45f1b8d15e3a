// The only translation unit of the server that includes Asio. One io thread runs everything
// here: the acceptor, a reader and a writer coroutine per connection, the UDP receive loop, the
// signal set, a sweep timer and (with --http-port) the HTTP listener for /metrics and /healthz.
// Errors come back as values (as_tuple); nothing here interprets a message, it only frames, budgets
// and moves bytes.
#include "vw/server/network.hpp"

#include <algorithm>
#include <array>
#include <cerrno>
#include <chrono>
#include <csignal>
#include <cstring>
#include <deque>
#include <list>
#include <map>
#include <mutex>
#include <thread>

#ifdef __linux__
#include <sys/socket.h>
#endif

#include <spdlog/spdlog.h>
#include <asio.hpp>
#include <asio/experimental/as_tuple.hpp>

#include "vw/net/datagram.hpp"
#include "vw/net/frames.hpp"
#include "vw/net/websocket.hpp"

namespace vw::server {
namespace {

// When a frame or datagram arrived: steady-clock seconds (the pump subtracts its start).
double arrival_seconds() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

using asio::ip::tcp;
using asio::ip::udp;
using Clock = std::chrono::steady_clock;
// Errors as values (Asio 1.22 keeps as_tuple in experimental).
constexpr auto use_nothrow = asio::experimental::as_tuple(asio::use_awaitable);
constexpr auto kLinger = std::chrono::seconds(2);  // after our FIN, wait this long for the peer's

double seconds_now() {
  return std::chrono::duration<double>(Clock::now().time_since_epoch()).count();
}

UdpEndpoint to_endpoint(const udp::endpoint& e) {
  UdpEndpoint out;
  const asio::ip::address_v6 v6 =
      e.address().is_v4() ? asio::ip::make_address_v6(asio::ip::v4_mapped, e.address().to_v4())
                          : e.address().to_v6();
  out.address = v6.to_bytes();
  out.port = e.port();
  return out;
}

udp::endpoint from_endpoint(const UdpEndpoint& e) {
  const asio::ip::address_v6 v6(e.address);
  if (v6.is_v4_mapped()) return {asio::ip::make_address_v4(asio::ip::v4_mapped, v6), e.port};
  return {v6, e.port};
}

struct Connection {
  Connection(tcp::socket s, ConnId conn_id, const net::ClientBudget& b)
      : socket(std::move(s)),
        wake(socket.get_executor()),
        linger(socket.get_executor()),
        id(conn_id),
        reader(b.max_frame_bytes),
        frames(b.frames_per_second, b.frame_burst),
        bytes(b.bytes_per_second, b.byte_burst) {
    wake.expires_at(asio::steady_timer::time_point::max());
  }
  tcp::socket socket;
  asio::steady_timer wake;    // cancelled to wake the writer
  asio::steady_timer linger;  // closes the socket if the peer never answers our FIN
  ConnId id;
  std::array<std::uint8_t, 16> address{};  // the peer's IP (IPv6 or IPv4-mapped)
  bool admitted = false;  // out of the handshake pool: its first frame (the Hello) arrived whole
  net::FrameReader reader;
  net::TokenBucket frames, bytes;
  std::deque<SharedBytes> queue;
  std::size_t queued_bytes = 0;
  std::shared_ptr<std::atomic<std::size_t>> backlog = std::make_shared<std::atomic<std::size_t>>(0);
  bool discarding = false;       // no more frames go to the tick (violation or closing)
  bool close_requested = false;  // close once the queue is written
  bool dead = false;             // socket closed
  bool writing = false;
  Clock::time_point write_started{};
  int loops = 2;  // reader and writer; the connection is forgotten when both end
  // A browser's connection, upgraded on the HTTP listener's /ws: the same session, its bytes in
  // binary WebSocket messages (one TCP frame each). The pong answers the newest ping; the
  // goodbye is the Close frame written after the last frame.
  std::optional<net::WsReader> ws;
  std::vector<std::uint8_t> ws_pong, ws_goodbye;
};
using ConnectionPtr = std::shared_ptr<Connection>;

struct OutItem {
  enum class Kind : std::uint8_t { Frame, Snapshot, Datagram, Close, Admit };
  Kind kind = Kind::Frame;
  ConnId conn = 0;
  SharedBytes bytes;
  UdpEndpoint to;
  std::vector<std::uint8_t> datagram;
};

class AsioNetwork final : public Network, public Transport {
 public:
  AsioNetwork(const ServerConfig& config, Inbox& inbox, std::function<void(int)> on_signal)
      : config_(config),
        budget_(client_budget(config)),
        inbox_(inbox),
        on_signal_(std::move(on_signal)),
        io_(1),
        acceptor_(io_),
        signals_(io_),
        sweep_(io_),
        http_acceptor_(io_) {}

  ~AsioNetwork() override { shutdown(0.0); }

  Result<void> bind(bool handle_signals) {
    asio::error_code ec;
    const auto address = asio::ip::make_address(config_.bind_address(), ec);
    if (ec) return fail("bad bind address " + config_.bind_address() + ": " + ec.message());
    const tcp::endpoint tep(address, config_.tcp_port);
    auto where = [&](const char* proto, std::uint16_t port) {
      return std::string(proto) + " " + address.to_string() + ":" + std::to_string(port);
    };
    if (acceptor_.open(tep.protocol(), ec); ec) {
      return fail("cannot open " + where("TCP", config_.tcp_port) + ": " + ec.message());
    }
    acceptor_.set_option(tcp::acceptor::reuse_address(true), ec);
    if (acceptor_.bind(tep, ec); ec) {
      return fail("cannot listen on " + where("TCP", config_.tcp_port) + ": " + ec.message() +
                  " (choose another --tcp-port, or 0 for any free port)");
    }
    if (acceptor_.listen(asio::socket_base::max_listen_connections, ec); ec) {
      return fail("cannot listen on " + where("TCP", config_.tcp_port) + ": " + ec.message());
    }
    tcp_port_ = acceptor_.local_endpoint().port();
    if (!config_.tcp_only) {
      udp_.emplace(io_);
      const udp::endpoint uep(address, config_.udp_port);
      if (udp_->open(uep.protocol(), ec); ec) {
        return fail("cannot open " + where("UDP", config_.udp_port) + ": " + ec.message());
      }
      if (udp_->bind(uep, ec); ec) {
        return fail("cannot bind " + where("UDP", config_.udp_port) + ": " + ec.message() +
                    " (choose another --udp-port, 0 for any free port, or --tcp-only)");
      }
      udp_->non_blocking(true, ec);  // a full send buffer drops a datagram, never blocks
      udp_port_ = udp_->local_endpoint().port();
    }
    if (config_.http_port) {
      const auto http_address = asio::ip::make_address(config_.http_bind, ec);
      if (ec) return fail("--http-bind: bad address '" + config_.http_bind + "': " + ec.message());
      const tcp::endpoint hep(http_address, *config_.http_port);
      const std::string http_where =
          "HTTP " + http_address.to_string() + ":" + std::to_string(*config_.http_port);
      if (http_acceptor_.open(hep.protocol(), ec); ec) {
        return fail("cannot open " + http_where + ": " + ec.message());
      }
      http_acceptor_.set_option(tcp::acceptor::reuse_address(true), ec);
      if (http_acceptor_.bind(hep, ec); ec) {
        return fail("cannot listen on " + http_where + ": " + ec.message() +
                    " (choose another --http-port or --http-bind)");
      }
      if (http_acceptor_.listen(asio::socket_base::max_listen_connections, ec); ec) {
        return fail("cannot listen on " + http_where + ": " + ec.message());
      }
      http_port_ = http_acceptor_.local_endpoint().port();
    }
    if (handle_signals) {
      signals_.add(SIGINT, ec);
      signals_.add(SIGTERM, ec);
      if (ec) return fail("cannot install the SIGINT/SIGTERM handler: " + ec.message());
    }
    handle_signals_ = handle_signals;
    return {};
  }

  std::uint16_t tcp_port() const override { return tcp_port_; }
  std::uint16_t udp_port() const override { return udp_port_; }
  std::uint16_t http_port() const override { return http_port_; }
  void set_http_handlers(http::Handlers handlers) override { http_handlers_ = std::move(handlers); }
  Transport& transport() override { return *this; }
  const NetworkCounters& counters() const override { return counters_; }
  std::size_t connection_count() const override { return connection_count_.load(); }

  void start() override {
    asio::co_spawn(io_, accept_loop(), asio::detached);
    if (udp_) asio::co_spawn(io_, udp_loop(), asio::detached);
    if (http_acceptor_.is_open()) asio::co_spawn(io_, http_accept_loop(), asio::detached);
    if (handle_signals_) wait_signal();
    sweep();
    thread_ = std::thread([this] {
      try {
        io_.run();
      } catch (const std::exception& e) {
        spdlog::critical("network thread failed: {}", e.what());
        inbox_.request_stop();
      }
    });
  }

  // ---- Transport (tick thread) ----
  void send_frame(ConnId conn, SharedBytes framed) override {
    pending_.push_back({OutItem::Kind::Frame, conn, std::move(framed), {}, {}});
  }
  void send_snapshot(ConnId conn, SharedBytes framed) override {
    pending_.push_back({OutItem::Kind::Snapshot, conn, std::move(framed), {}, {}});
  }
  void send_datagram(const UdpEndpoint& to, std::vector<std::uint8_t> datagram) override {
    pending_.push_back({OutItem::Kind::Datagram, 0, nullptr, to, std::move(datagram)});
  }
  void close(ConnId conn) override { pending_.push_back({OutItem::Kind::Close, conn, {}, {}, {}}); }
  void admit(ConnId conn) override { pending_.push_back({OutItem::Kind::Admit, conn, {}, {}, {}}); }
  void set_reliable_queue_bound(std::size_t bytes) override { budget_.max_reliable_queue = bytes; }

  void flush() override {
    if (pending_.empty()) return;
    bool post = false;
    {
      std::lock_guard lock(out_mutex_);
      if (outbox_.empty()) {
        outbox_.swap(pending_);
      } else {
        for (auto& item : pending_) outbox_.push_back(std::move(item));
      }
      post = !posted_;
      posted_ = true;
    }
    pending_.clear();
    if (post) asio::post(io_, [this] { deliver(); });
  }

  void shutdown(double grace_seconds) override {
    if (!thread_.joinable()) return;
    asio::post(io_, [this] {
      stopping_ = true;
      asio::error_code ec;
      acceptor_.close(ec);
      http_acceptor_.close(ec);
      signals_.cancel(ec);
      sweep_.cancel();
    });
    const auto deadline = Clock::now() + std::chrono::duration<double>(grace_seconds);
    while (connection_count_.load() > 0 && Clock::now() < deadline) {
      std::this_thread::sleep_for(std::chrono::milliseconds(5));
    }
    asio::post(io_, [this] {
      asio::error_code ec;
      for (auto& [id, c] : connections_) c->socket.close(ec);
      if (udp_) udp_->close(ec);
      io_.stop();
    });
    thread_.join();
  }

 private:
  // ---- io thread ----
  void deliver() {
    std::vector<OutItem> items;
    {
      std::lock_guard lock(out_mutex_);
      items.swap(outbox_);
      posted_ = false;
    }
    // Datagrams first (snapshots are what is late-sensitive), in one batch; frames go to their
    // connections' queues.
    send_datagrams(items);
    for (OutItem& item : items) {
      if (item.kind == OutItem::Kind::Datagram) continue;
      auto it = connections_.find(item.conn);
      if (it == connections_.end()) continue;
      Connection& c = *it->second;
      if (c.dead) continue;
      switch (item.kind) {
        // A snapshot is queued like any frame: frames are sealed with consecutive numbers, so
        // one replaced or reordered would fail to open (the tick skips snapshots instead while a
        // TCP-only client's backlog is high).
        case OutItem::Kind::Snapshot:
        case OutItem::Kind::Frame:
          if (c.close_requested) break;
          if (c.queued_bytes + item.bytes->size() > budget_.max_reliable_queue) {
            ++counters_.slow_clients;
            kill(c, "send queue over " + std::to_string(budget_.max_reliable_queue >> 10) +
                        " KiB (what a client can need at once): the client does not read");
            break;
          }
          c.queued_bytes += item.bytes->size();
          c.backlog->store(c.queued_bytes);
          c.queue.push_back(std::move(item.bytes));
          c.wake.cancel();
          break;
        case OutItem::Kind::Admit:
          leave_handshake_pool(c);
          break;
        case OutItem::Kind::Close:
          c.close_requested = true;
          c.discarding = true;
          c.wake.cancel();
          break;
        case OutItem::Kind::Datagram:
          break;
      }
    }
  }

  // The pump's datagrams in order: sendmmsg in batches on Linux (one system call for up to
  // kBatch datagrams; the headers' arrays are kept across pumps, so nothing is allocated per
  // datagram here), send_to one by one elsewhere. A full socket buffer drops the rest of a batch.
  void send_datagrams(const std::vector<OutItem>& items) {
    if (!udp_ || stopping_) return;
#ifdef __linux__
    constexpr std::size_t kBatch = 64;
    if (mmsg_.size() < kBatch) {
      mmsg_.resize(kBatch);
      iov_.resize(kBatch);
      addr_.resize(kBatch);
    }
    const int fd = udp_->native_handle();
    std::size_t n = 0;
    auto send_batch = [&] {
      std::size_t at = 0;
      while (at < n) {
        const int sent = ::sendmmsg(fd, mmsg_.data() + at, static_cast<unsigned>(n - at), 0);
        if (sent <= 0) {
          if (sent < 0 && errno == EINTR) continue;
          counters_.datagrams_send_failed += n - at;  // EAGAIN: the socket buffer is full
          break;
        }
        for (std::size_t k = at; k < at + static_cast<std::size_t>(sent); ++k) {
          counters_.bytes_out += mmsg_[k].msg_len;
        }
        counters_.datagrams_out += static_cast<std::uint64_t>(sent);
        at += static_cast<std::size_t>(sent);
      }
      n = 0;
    };
    for (const OutItem& item : items) {
      if (item.kind != OutItem::Kind::Datagram) continue;
      const udp::endpoint to = from_endpoint(item.to);
      std::memcpy(&addr_[n], to.data(), to.size());
      iov_[n] = {const_cast<std::uint8_t*>(item.datagram.data()), item.datagram.size()};
      mmsg_[n] = {};
      mmsg_[n].msg_hdr.msg_name = &addr_[n];
      mmsg_[n].msg_hdr.msg_namelen = static_cast<socklen_t>(to.size());
      mmsg_[n].msg_hdr.msg_iov = &iov_[n];
      mmsg_[n].msg_hdr.msg_iovlen = 1;
      if (++n == kBatch) send_batch();
    }
    send_batch();
#else
    for (const OutItem& item : items) {
      if (item.kind == OutItem::Kind::Datagram) send_datagram_now(item);
    }
#endif
  }

  void send_datagram_now(const OutItem& item) {
    if (!udp_ || stopping_) return;
    asio::error_code ec;
    const std::size_t n = udp_->send_to(asio::buffer(item.datagram), from_endpoint(item.to), 0, ec);
    if (ec) {
      ++counters_.datagrams_send_failed;  // would_block: the socket buffer is full; drop it
      return;
    }
    counters_.bytes_out += n;
    ++counters_.datagrams_out;
  }

  // The peer is gone or hopeless: close now, tell the tick.
  void kill(Connection& c, std::string reason) {
    if (c.dead) return;
    c.dead = true;
    c.discarding = true;
    asio::error_code ec;
    c.socket.close(ec);
    c.wake.cancel();
    c.linger.cancel();
    NetEvent e;
    e.kind = NetEvent::Kind::Closed;
    e.conn = c.id;
    e.reason = std::move(reason);
    inbox_.push(std::move(e));
  }

  void violation(Connection& c, proto::ErrorCode code, std::string reason) {
    c.discarding = true;  // the tick sends the Error and closes
    NetEvent e;
    e.kind = NetEvent::Kind::Violation;
    e.conn = c.id;
    e.code = code;
    e.reason = std::move(reason);
    inbox_.push(std::move(e));
  }

  void loop_done(const ConnectionPtr& c) {
    if (--c->loops > 0) return;
    leave_handshake_pool(*c);
    uncount(connections_by_address_, c->address);
    connections_.erase(c->id);
    --connection_count_;
  }

  using AddressCounts = std::map<std::array<std::uint8_t, 16>, std::size_t>;
  static std::size_t count(const AddressCounts& counts, const std::array<std::uint8_t, 16>& a) {
    auto it = counts.find(a);
    return it == counts.end() ? 0 : it->second;
  }
  static void uncount(AddressCounts& counts, const std::array<std::uint8_t, 16>& address) {
    auto it = counts.find(address);
    if (it != counts.end() && --it->second == 0) counts.erase(it);
  }

  void leave_handshake_pool(Connection& c) {
    if (c.admitted) return;
    c.admitted = true;
    --handshakes_;
    uncount(handshakes_by_address_, c.address);
  }

  // Handshakes (connections before an accepted Hello) have their own pool, so that half-open or
  // slow connections cannot hold the client slots, and one address cannot hold the whole pool.
  // `hello_waiting`: its whole first frame is in the socket already (hello_waiting()), so it
  // would leave the pool at its first read: the pool's limits do not apply.
  const char* refuse_reason(const std::array<std::uint8_t, 16>& address,
                            bool hello_waiting = false) const {
    if (connections_.size() >=
        static_cast<std::size_t>(config_.max_clients + config_.max_handshakes))
      return "too many connections";
    if (hello_waiting) return nullptr;
    if (handshakes_ >= static_cast<std::size_t>(config_.max_handshakes))
      return "too many handshakes in progress; retry shortly";
    if (config_.max_connections_per_address > 0 &&
        count(connections_by_address_, address) >=
            static_cast<std::size_t>(config_.max_connections_per_address))
      return "too many connections from your address";
    if (count(handshakes_by_address_, address) >=
        static_cast<std::size_t>(config_.max_handshakes_per_address))
      return "too many handshakes in progress from your address; retry shortly";
    return nullptr;
  }

  asio::awaitable<void> accept_loop() {
    asio::steady_timer backoff(io_);
    for (;;) {
      auto [ec, socket] = co_await acceptor_.async_accept(use_nothrow);
      if (stopping_ || ec == asio::error::operation_aborted) co_return;
      if (ec) {
        spdlog::warn("accept failed: {}", ec.message());  // e.g. out of file descriptors
        backoff.expires_after(std::chrono::milliseconds(50));
        co_await backoff.async_wait(use_nothrow);
        continue;
      }
      asio::error_code ignored;
      const auto peer = socket.remote_endpoint(ignored);
      const UdpEndpoint peer_address = to_endpoint(udp::endpoint(peer.address(), peer.port()));
      const bool waiting = hello_waiting(socket);
      if (const char* why = refuse_reason(peer_address.address, waiting)) {
        ++counters_.refused;
        // Fits any socket buffer: written at once or not at all, never waited for.
        auto frame = net::frame(net::build_error(proto::ErrorCode::ServerFull, why, true));
        socket.non_blocking(true, ignored);
        if (frame) socket.send(asio::buffer(*frame), 0, ignored);
        socket.shutdown(tcp::socket::shutdown_both, ignored);
        socket.close(ignored);
        continue;
      }
      adopt(std::move(socket), peer_address.address, std::nullopt, {}, !waiting);
    }
  }

  // A whole frame is already waiting in a just-accepted socket (peeked, not read). Connections
  // queue in the listen backlog while the io thread shares a loaded core, and are then accepted
  // in a burst before any of them is read: those that sent their Hello are not slow.
  static bool hello_waiting(tcp::socket& socket) {
    asio::error_code ec;
    const std::size_t available = socket.available(ec);
    if (ec || available < net::kFrameHeaderBytes) return false;
    std::array<std::uint8_t, net::kFrameHeaderBytes> header{};
    if (socket.receive(asio::buffer(header), tcp::socket::message_peek, ec) != header.size() || ec)
      return false;
    const std::size_t length = std::size_t{header[0]} | std::size_t{header[1]} << 8 |
                               std::size_t{header[2]} << 16 | std::size_t{header[3]} << 24;
    return available >= net::kFrameHeaderBytes + length;
  }

  // A new session's connection (TCP, or a WebSocket with the bytes that followed its handshake).
  // `in_pool`: false when its Hello is waiting whole already (hello_waiting()).
  void adopt(tcp::socket socket, const std::array<std::uint8_t, 16>& address,
             std::optional<net::WsReader> ws, std::span<const std::uint8_t> early,
             bool in_pool = true) {
    asio::error_code ignored;
    socket.set_option(tcp::no_delay(true), ignored);
    ++counters_.accepted;
    auto c = std::make_shared<Connection>(std::move(socket), next_id_++, budget_);
    c->address = address;
    c->ws = std::move(ws);
    if (in_pool) {
      ++handshakes_;
      ++handshakes_by_address_[c->address];
    } else {
      c->admitted = true;
    }
    ++connections_by_address_[c->address];
    connections_[c->id] = c;
    ++connection_count_;
    NetEvent e;
    e.kind = NetEvent::Kind::Connected;
    e.conn = c->id;
    e.backlog = c->backlog;
    e.frames_only = c->ws.has_value();
    inbox_.push(std::move(e));
    if (!early.empty()) received(*c, early);
    asio::co_spawn(io_, read_loop(c), asio::detached);
    asio::co_spawn(io_, write_loop(c), asio::detached);
  }

  asio::awaitable<void> read_loop(ConnectionPtr c) {
    std::array<std::uint8_t, 16384> buf;
    for (;;) {
      auto [ec, n] = co_await c->socket.async_read_some(asio::buffer(buf), use_nothrow);
      if (ec) {
        kill(*c, ec == asio::error::eof ? "the peer closed the connection" : ec.message());
        break;
      }
      received(*c, std::span<const std::uint8_t>(buf.data(), n));
    }
    loop_done(c);
  }

  // Bytes from the socket: budgets, then (WebSocket) messages, then frames to the tick.
  void received(Connection& c, std::span<const std::uint8_t> bytes) {
    counters_.bytes_in += bytes.size();
    if (c.discarding) return;  // until the peer closes or the linger timer does
    const double now = seconds_now();
    if (!c.bytes.take(now, static_cast<double>(bytes.size()))) {
      violation(
          c, proto::ErrorCode::RateLimited,
          "more than " + std::to_string(int(budget_.bytes_per_second / 1024)) + " KiB per second");
      return;
    }
    if (!c.ws) return frames_received(c, bytes, now);
    if (auto fed = c.ws->feed(bytes); !fed) {
      c.ws_goodbye = net::ws_close(fed.error().code, fed.error().message);
      violation(c,
                fed.error().code == net::WsClose::TooBig ? proto::ErrorCode::TooLarge
                                                         : proto::ErrorCode::Malformed,
                fed.error().message);
      return;
    }
    while (auto event = c.ws->pop()) {
      switch (event->kind) {
        case net::WsEvent::Kind::Message:
          frames_received(c, event->payload, now);
          break;
        case net::WsEvent::Kind::Ping:
          if (!c.frames.take(now)) {
            violation(c, proto::ErrorCode::RateLimited,
                      "more than " + std::to_string(int(budget_.frames_per_second)) +
                          " frames per second");
            return;
          }
          c.ws_pong = net::ws_frame(net::WsOpcode::Pong, event->payload);
          c.wake.cancel();
          break;
        case net::WsEvent::Kind::Pong:
          break;
        case net::WsEvent::Kind::Close: {
          // As a FIN: the tick ends the session, the writer answers with our Close.
          c.ws_goodbye = net::ws_close(net::WsClose::Normal);
          c.discarding = true;
          NetEvent e;
          e.kind = NetEvent::Kind::Closed;
          e.conn = c.id;
          e.reason = "the peer closed the WebSocket";
          inbox_.push(std::move(e));
          return;
        }
      }
      if (c.discarding) return;
    }
  }

  void frames_received(Connection& c, std::span<const std::uint8_t> bytes, double now) {
    if (auto fed = c.reader.feed(bytes); !fed) {
      const bool empty = fed.error().message.find("empty") != std::string::npos;
      violation(c, empty ? proto::ErrorCode::Malformed : proto::ErrorCode::TooLarge,
                fed.error().message);
      return;
    }
    while (auto payload = c.reader.pop()) {
      if (!c.frames.take(now)) {
        violation(
            c, proto::ErrorCode::RateLimited,
            "more than " + std::to_string(int(budget_.frames_per_second)) + " frames per second");
        break;
      }
      // A whole first frame (the Hello) is all a client can do: what remains of its handshake
      // waits on the tick, and a tick slowed by load must not refuse the joins queued behind it.
      leave_handshake_pool(c);
      NetEvent e;
      e.kind = NetEvent::Kind::Frame;
      e.conn = c.id;
      e.received_at = arrival_seconds();
      e.bytes.assign(payload->begin(), payload->end());
      inbox_.push(std::move(e));
    }
  }

  asio::awaitable<void> write_loop(ConnectionPtr c) {
    std::vector<SharedBytes> batch;
    std::vector<asio::const_buffer> buffers;
    std::vector<std::array<std::uint8_t, net::kWsMaxHeaderBytes>> headers;
    std::vector<std::uint8_t> pong;
    while (!c->dead) {
      if (c->queue.empty() && c->ws_pong.empty()) {
        if (c->close_requested) break;
        c->wake.expires_at(asio::steady_timer::time_point::max());
        co_await c->wake.async_wait(use_nothrow);
        continue;
      }
      batch.clear();
      buffers.clear();
      while (!c->queue.empty() && batch.size() < 64) {
        c->queued_bytes -= c->queue.front()->size();
        batch.push_back(std::move(c->queue.front()));
        c->queue.pop_front();
      }
      c->backlog->store(c->queued_bytes);
      if (c->ws) {
        pong.swap(c->ws_pong);
        c->ws_pong.clear();
        ws_buffers(batch, pong, headers, buffers);
      } else {
        for (const auto& b : batch) buffers.emplace_back(asio::buffer(*b));
      }
      c->writing = true;
      c->write_started = Clock::now();
      auto [ec, written] = co_await asio::async_write(c->socket, buffers, use_nothrow);
      c->writing = false;
      counters_.bytes_out += written;
      if (ec) {
        kill(*c, ec.message());
        break;
      }
    }
    if (!c->dead && c->ws) {
      // The WebSocket's closing handshake: our Close after the last message.
      if (c->ws_goodbye.empty()) c->ws_goodbye = net::ws_close(net::WsClose::Normal);
      c->writing = true;
      c->write_started = Clock::now();
      auto [ec, written] =
          co_await asio::async_write(c->socket, asio::buffer(c->ws_goodbye), use_nothrow);
      c->writing = false;
      counters_.bytes_out += written;
      if (ec) kill(*c, ec.message());
    }
    if (!c->dead) {
      // Graceful: our FIN after the last frame, then the reader drains until the peer's FIN
      // (closing with unread bytes would reset the connection and lose the Error or Bye).
      asio::error_code ec;
      c->socket.shutdown(tcp::socket::shutdown_send, ec);
      c->linger.expires_after(kLinger);
      co_await c->linger.async_wait(use_nothrow);
      if (!c->dead) {
        c->dead = true;
        c->socket.close(ec);
      }
    }
    loop_done(c);
  }

  // Each TCP frame of the batch as one binary WebSocket message (a buffer may hold several
  // frames: a snapshot's parts), a pending pong first. The frames are ours: their prefixes hold.
  static void ws_buffers(const std::vector<SharedBytes>& batch,
                         const std::vector<std::uint8_t>& pong,
                         std::vector<std::array<std::uint8_t, net::kWsMaxHeaderBytes>>& headers,
                         std::vector<asio::const_buffer>& buffers) {
    std::size_t frames = 0;
    for (const auto& b : batch) {
      for (std::size_t at = 0; at + net::kFrameHeaderBytes <= b->size(); ++frames) {
        at += net::kFrameHeaderBytes + frame_length(*b, at);
      }
    }
    headers.resize(frames);  // no reallocation below: buffers point into it
    if (!pong.empty()) buffers.emplace_back(asio::buffer(pong));
    std::size_t h = 0;
    for (const auto& b : batch) {
      for (std::size_t at = 0; at + net::kFrameHeaderBytes <= b->size(); ++h) {
        const std::size_t n =
            std::min(net::kFrameHeaderBytes + frame_length(*b, at), b->size() - at);
        const std::size_t used = net::ws_frame_header(net::WsOpcode::Binary, n, headers[h]);
        buffers.emplace_back(asio::buffer(headers[h].data(), used));
        buffers.emplace_back(asio::buffer(b->data() + at, n));
        at += n;
      }
    }
  }
  static std::size_t frame_length(const std::vector<std::uint8_t>& b, std::size_t at) {
    return std::size_t{b[at]} | std::size_t{b[at + 1]} << 8 | std::size_t{b[at + 2]} << 16 |
           std::size_t{b[at + 3]} << 24;
  }

  // One arrived datagram of n bytes (n may exceed the buffer: the kernel's real length).
  void on_udp(const udp::endpoint& from, const std::uint8_t* data, std::size_t n) {
    counters_.bytes_in += n;
    if (n > net::kMaxDatagramBytes) {
      ++counters_.datagrams_oversize;
      return;
    }
    NetEvent e;
    e.kind = NetEvent::Kind::Datagram;
    e.from = to_endpoint(from);
    e.received_at = arrival_seconds();
    e.bytes.assign(data, data + n);
    if (!inbox_.push(std::move(e))) ++counters_.datagrams_dropped_inbox;
  }

#ifdef __linux__
  // Wait until the socket is readable, then drain it with recvmmsg, kBatch datagrams a call,
  // into buffers kept for the server's life.
  asio::awaitable<void> udp_loop() {
    constexpr std::size_t kBatch = 32, kSlot = net::kMaxDatagramBytes + 1;
    std::vector<std::uint8_t> bufs(kBatch * kSlot);
    std::vector<mmsghdr> msgs(kBatch);
    std::vector<iovec> iov(kBatch);
    std::vector<sockaddr_storage> from(kBatch);
    const int fd = udp_->native_handle();
    for (;;) {
      auto [ec] = co_await udp_->async_wait(udp::socket::wait_read, use_nothrow);
      if (stopping_ || ec == asio::error::operation_aborted) co_return;
      if (ec) continue;
      for (;;) {
        for (std::size_t k = 0; k < kBatch; ++k) {
          iov[k] = {bufs.data() + k * kSlot, kSlot};
          msgs[k] = {};
          msgs[k].msg_hdr.msg_name = &from[k];
          msgs[k].msg_hdr.msg_namelen = sizeof(sockaddr_storage);
          msgs[k].msg_hdr.msg_iov = &iov[k];
          msgs[k].msg_hdr.msg_iovlen = 1;
        }
        // MSG_TRUNC: msg_len is the datagram's real length, so oversize ones are still seen.
        const int got = ::recvmmsg(fd, msgs.data(), static_cast<unsigned>(kBatch),
                                   MSG_DONTWAIT | MSG_TRUNC, nullptr);
        if (got < 0 && errno == EINTR) continue;
        if (got <= 0) break;  // EAGAIN: drained (or an ICMP error reported on the socket)
        for (std::size_t k = 0; k < static_cast<std::size_t>(got); ++k) {
          udp::endpoint ep;
          std::memcpy(ep.data(), &from[k], msgs[k].msg_hdr.msg_namelen);
          ep.resize(msgs[k].msg_hdr.msg_namelen);
          on_udp(ep, bufs.data() + k * kSlot, msgs[k].msg_len);
        }
        if (static_cast<std::size_t>(got) < kBatch) break;
      }
    }
  }
#else
  asio::awaitable<void> udp_loop() {
    std::vector<std::uint8_t> buf(65536);  // the largest UDP payload: oversize ones are seen
    udp::endpoint from;
    for (;;) {
      auto [ec, n] = co_await udp_->async_receive_from(asio::buffer(buf), from, use_nothrow);
      if (stopping_ || ec == asio::error::operation_aborted) co_return;
      if (ec) continue;  // e.g. ICMP errors reported on the socket
      on_udp(from, buf.data(), n);
    }
  }
#endif

  // ---- HTTP: GET /metrics and /healthz (http.hpp) ----
  // Each request is bounded (kMaxHeaderBytes; kHeaderTimeoutSeconds from accept to the blank
  // line, kTimeoutSeconds to the last byte written; kMaxConnections at once) and touches no game
  // connection: its own acceptor, its own counters; a rendering is a copy of the last published
  // stats, never a wait on the tick. When full, a newcomer closes an answered connection still
  // lingering, or else the one that has waited longest for its request head, so slow, idle or
  // unclosed connections cannot keep a health probe (which sends its request at once) out.
  struct HttpConnection {
    explicit HttpConnection(tcp::socket s)
        : socket(std::move(s)), deadline(socket.get_executor()) {}
    tcp::socket socket;
    asio::steady_timer deadline;
    std::list<std::shared_ptr<HttpConnection>>::iterator evictable;  // valid while in_evictable
    bool in_evictable = false;  // in http_evictable_: no request head yet, or answered
    bool counted = true;        // in http_active_ (an evicted one leaves it at once)
  };
  void http_unlist(HttpConnection& c) {
    if (!c.in_evictable) return;
    http_evictable_.erase(c.evictable);
    c.in_evictable = false;
  }

  asio::awaitable<void> http_accept_loop() {
    asio::steady_timer backoff(io_);
    for (;;) {
      auto [ec, socket] = co_await http_acceptor_.async_accept(use_nothrow);
      if (stopping_ || ec == asio::error::operation_aborted) co_return;
      if (ec) {
        spdlog::warn("HTTP accept failed: {}", ec.message());
        backoff.expires_after(std::chrono::milliseconds(50));
        co_await backoff.async_wait(use_nothrow);
        continue;
      }
      asio::error_code ignored;
      if (http_active_ >= http::kMaxConnections) {
        ++counters_.http_refused;
        if (http_evictable_.empty()) {  // every one is being answered: they end within 5 s
          socket.close(ignored);
          continue;
        }
        const auto victim = http_evictable_.front();
        http_unlist(*victim);
        victim->counted = false;
        --http_active_;
        victim->socket.close(ignored);
      }
      ++http_active_;
      auto c = std::make_shared<HttpConnection>(std::move(socket));
      c->evictable = http_evictable_.insert(http_evictable_.end(), c);
      c->in_evictable = true;
      asio::co_spawn(io_, http_session(std::move(c)), asio::detached);
    }
  }

  asio::awaitable<void> http_session(std::shared_ptr<HttpConnection> c) {
    // The watchdog: closing the socket ends whichever read or write is pending.
    auto arm = [c](Clock::time_point at) {
      c->deadline.expires_at(at);
      c->deadline.async_wait([c](const asio::error_code& ec) {
        if (ec) return;
        asio::error_code ignored;
        c->socket.close(ignored);
      });
    };
    const auto accepted = Clock::now();
    auto after = [accepted](double seconds) {
      return accepted +
             std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(seconds));
    };
    arm(after(http::kHeaderTimeoutSeconds));
    std::string received;
    std::array<char, 2048> buf;
    http::ParseResult parsed;
    bool open = true;
    while (parsed.status == http::Parse::Incomplete) {
      auto [ec, n] = co_await c->socket.async_read_some(asio::buffer(buf), use_nothrow);
      if (ec) {
        open = false;  // closed by the peer or by the watchdog: nothing to answer
        break;
      }
      received.append(buf.data(), n);
      parsed = http::parse_request(received);
      if (parsed.status == http::Parse::Incomplete && received.size() > http::kMaxHeaderBytes) {
        parsed.status = http::Parse::TooLarge;
      }
    }
    http_unlist(*c);
    if (open && !stopping_ && parsed.status == http::Parse::Complete &&
        http::is_websocket_request(parsed.request)) {
      arm(after(http::kTimeoutSeconds));
      co_await websocket_upgrade(c, parsed, std::string_view(received).substr(parsed.head_bytes));
      co_return;
    }
    if (open && !stopping_) {
      arm(after(http::kTimeoutSeconds));
      const std::string reply = http::respond(parsed, http_handlers_);
      auto [ec, written] = co_await asio::async_write(c->socket, asio::buffer(reply), use_nothrow);
      if (!ec) {
        ++counters_.http_requests;
        // Our FIN, then drain what the client still sends (closing with unread bytes would
        // reset the connection and could lose the response), until its FIN or the deadline.
        asio::error_code ignored;
        c->socket.shutdown(tcp::socket::shutdown_send, ignored);
        arm(std::min(c->deadline.expiry(), Clock::now() + std::chrono::seconds(1)));
        // Answered: the first to go when a newcomer needs the room.
        c->evictable = http_evictable_.insert(http_evictable_.begin(), c);
        c->in_evictable = true;
        for (;;) {
          auto [rec, rn] = co_await c->socket.async_read_some(asio::buffer(buf), use_nothrow);
          if (rec) break;
        }
      }
    }
    http_unlist(*c);
    c->deadline.cancel();
    asio::error_code ignored;
    c->socket.close(ignored);
    if (c->counted) --http_active_;
  }

  // GET /ws with Upgrade: websocket. Refused like a TCP connection (the same pools) before the
  // 101; after it the socket leaves the HTTP pool and is a session's connection.
  asio::awaitable<void> websocket_upgrade(std::shared_ptr<HttpConnection> c,
                                          const http::ParseResult& parsed, std::string_view early) {
    asio::error_code ignored;
    const auto peer = c->socket.remote_endpoint(ignored);
    const auto address = to_endpoint(udp::endpoint(peer.address(), peer.port())).address;
    auto handshake = http::websocket_handshake(parsed.request);
    const char* why = handshake.ok ? refuse_reason(address) : nullptr;
    if (why) {
      ++counters_.refused;
      handshake = {false,
                   http::response(503, "text/plain; charset=utf-8",
                                  std::string("WebSocket: ") + why + "\n", "Retry-After: 1\r\n")};
    }
    auto [ec, written] =
        co_await asio::async_write(c->socket, asio::buffer(handshake.response), use_nothrow);
    if (!ec && handshake.ok) ++counters_.http_requests;
    why = handshake.ok && !ec && !stopping_ ? refuse_reason(address) : "closed";
    c->deadline.cancel();
    if (c->counted) {
      c->counted = false;
      --http_active_;
    }
    if (why) {
      c->socket.shutdown(tcp::socket::shutdown_both, ignored);
      c->socket.close(ignored);
      co_return;
    }
    const auto bytes = std::span(reinterpret_cast<const std::uint8_t*>(early.data()), early.size());
    adopt(std::move(c->socket), address,
          net::WsReader(net::kMaxClientFrameBytes + net::kFrameHeaderBytes), bytes);
  }

  void wait_signal() {
    signals_.async_wait([this](const asio::error_code& ec, int signo) {
      if (ec || stopping_) return;
      on_signal_(signo);
      wait_signal();
    });
  }

  // Once a second: a writer stuck longer than the timeout means a client that stopped reading.
  void sweep() {
    sweep_.expires_after(std::chrono::seconds(1));
    sweep_.async_wait([this](const asio::error_code& ec) {
      if (ec || stopping_) return;
      const auto limit = std::chrono::duration<double>(config_.timeout);
      const auto now = Clock::now();
      std::vector<ConnectionPtr> stalled;
      for (auto& [id, c] : connections_) {
        if (c->writing && !c->dead && now - c->write_started > limit) stalled.push_back(c);
      }
      for (auto& c : stalled) {
        ++counters_.slow_clients;
        kill(*c, "a write stalled for " + std::to_string(int(config_.timeout)) + " s");
      }
      sweep();
    });
  }

  ServerConfig config_;
  net::ClientBudget budget_;
  Inbox& inbox_;
  std::function<void(int)> on_signal_;
  asio::io_context io_;
  tcp::acceptor acceptor_;
  std::optional<udp::socket> udp_;
#ifdef __linux__
  std::vector<mmsghdr> mmsg_;  // send_datagrams()' batch, reused
  std::vector<iovec> iov_;
  std::vector<sockaddr_storage> addr_;
#endif
  asio::signal_set signals_;
  asio::steady_timer sweep_;
  bool handle_signals_ = false;
  std::thread thread_;
  std::uint16_t tcp_port_ = 0, udp_port_ = 0;
  tcp::acceptor http_acceptor_;  // closed when there is no --http-port
  std::uint16_t http_port_ = 0;
  http::Handlers http_handlers_;
  std::size_t http_active_ = 0;  // io thread only
  // Closed first when full: answered ones lingering for the peer's FIN, then those without a
  // request head, oldest first (a probe sends its head at once, so it is never among the oldest).
  std::list<std::shared_ptr<HttpConnection>> http_evictable_;

  // io thread only
  std::map<ConnId, ConnectionPtr> connections_;
  std::size_t handshakes_ = 0;
  AddressCounts handshakes_by_address_, connections_by_address_;
  ConnId next_id_ = 1;
  bool stopping_ = false;
  std::atomic<std::size_t> connection_count_{0};

  // tick thread -> io thread
  std::vector<OutItem> pending_;  // tick thread only
  std::mutex out_mutex_;
  std::vector<OutItem> outbox_;
  bool posted_ = false;

  NetworkCounters counters_;
};

}  // namespace

Result<std::unique_ptr<Network>> Network::open(const ServerConfig& config, Inbox& inbox,
                                               bool handle_signals,
                                               std::function<void(int)> on_signal) {
  auto net = std::make_unique<AsioNetwork>(config, inbox, std::move(on_signal));
  if (auto r = net->bind(handle_signals); !r) return std::unexpected(r.error());
  return std::unique_ptr<Network>(std::move(net));
}

}  // namespace vw::server
