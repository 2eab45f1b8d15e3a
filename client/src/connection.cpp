// The only Asio in the client: sockets and timers around the pure ClientSession. Every handler
// runs on the thread that runs the context; each holds the Impl alive (shared_from_this), so a
// Connection may be destroyed while operations are still pending.
#include "vw/client/connection.hpp"

#include <algorithm>
#include <array>
#include <charconv>
#include <deque>

#include <asio.hpp>
#include <nlohmann/json.hpp>

namespace vw::client {

using namespace std::chrono_literals;

Result<ServerAddress> ServerAddress::parse(const std::string& text, const std::string& flag) {
  ServerAddress a;
  const auto colon = text.rfind(':');
  a.host = colon == std::string::npos ? text : text.substr(0, colon);
  if (a.host.empty()) return fail(flag + ": expected HOST:PORT, got '" + text + "'");
  if (colon != std::string::npos) {
    const std::string p = text.substr(colon + 1);
    unsigned v = 0;
    auto [ptr, ec] = std::from_chars(p.data(), p.data() + p.size(), v);
    if (ec != std::errc{} || ptr != p.data() + p.size() || v == 0 || v > 65535) {
      return fail(flag + ": the port must be a number in 1..65535, got '" + p + "'");
    }
    a.port = static_cast<std::uint16_t>(v);
  }
  return a;
}

Result<std::vector<ServerAddress>> ServerAddress::parse_list(const std::string& text,
                                                             const std::string& flag) {
  std::vector<ServerAddress> out;
  for (std::size_t at = 0; at <= text.size();) {
    const auto comma = std::min(text.find(',', at), text.size());
    auto a = parse(text.substr(at, comma - at), flag);
    if (!a) return fail(a.error().message + " (a list is HOST:PORT,HOST:PORT,...)");
    out.push_back(*a);
    at = comma + 1;
  }
  return out;
}

struct IoContext::Impl {
  asio::io_context io{1};
};

IoContext::IoContext() : impl_(std::make_unique<Impl>()) {}
IoContext::~IoContext() = default;
void IoContext::run_for(std::chrono::milliseconds d) {
  impl_->io.restart();
  impl_->io.run_for(d);
}
void IoContext::poll() {
  impl_->io.restart();
  impl_->io.poll();
}
void IoContext::stop() {
  impl_->io.stop();
}

std::int64_t Connection::now_us() {
  return std::chrono::duration_cast<std::chrono::microseconds>(
             std::chrono::steady_clock::now().time_since_epoch())
      .count();
}

struct Connection::Impl : std::enable_shared_from_this<Connection::Impl> {
  Impl(asio::io_context& io, ServerAddress server, ClientOptions options,
       std::shared_ptr<MeshCache> cache)
      : tcp(io),
        udp(io),
        timer(io),
        server_(std::move(server)),
        session(std::move(options), std::move(cache)) {}

  asio::ip::tcp::socket tcp;
  asio::ip::udp::socket udp;
  asio::steady_timer timer;
  ServerAddress server_;
  ClientSession session;
  std::function<void(Connection&, std::int64_t)> on_tick;
  Connection* owner = nullptr;

  asio::ip::address address{};
  std::vector<std::uint8_t> tcp_buf = std::vector<std::uint8_t>(16 * 1024);
  std::array<std::uint8_t, 1500> udp_buf{};
  std::deque<std::vector<std::uint8_t>> write_queue;
  std::size_t queued_bytes = 0;
  bool writing = false, tcp_up = false, udp_up = false, sockets_closed = false;
  std::int64_t close_deadline_us = 0;  // while closing: give up flushing after this

  static constexpr std::size_t kMaxQueuedBytes = 4u << 20;

  void start() {
    asio::error_code ec;
    address = asio::ip::make_address(server_.host, ec);
    if (ec) {
      asio::ip::tcp::resolver resolver(tcp.get_executor());
      auto results = resolver.resolve(server_.host, std::to_string(server_.port), ec);
      if (ec || results.empty()) {
        return fail_transport("cannot resolve " + server_.host + ": " + ec.message());
      }
      address = results.begin()->endpoint().address();
    }
    auto self = shared_from_this();
    tcp.async_connect({address, server_.port}, [self](asio::error_code e) { self->connected(e); });
    arm_timer(session.options().handshake_timeout_us);
  }

  void connected(asio::error_code ec) {
    if (sockets_closed) return;
    if (ec) {
      return fail_transport("cannot connect to " + server_.str() + ": " + ec.message());
    }
    tcp_up = true;
    asio::error_code ignored;
    tcp.set_option(asio::ip::tcp::no_delay(true), ignored);
    session.on_connected(Connection::now_us());
    flush();
    read_tcp();
    arm_timer(0);
  }

  void arm_timer(std::int64_t delay_us) {
    if (sockets_closed) return;
    if (delay_us <= 0) {
      delay_us = static_cast<std::int64_t>(1e6 / session.options().input_rate_hz);
      if (session.state() != SessionState::Streaming)
        delay_us = std::min<std::int64_t>(delay_us, 5000);
    }
    timer.expires_after(std::chrono::microseconds(delay_us));
    auto self = shared_from_this();
    timer.async_wait([self](asio::error_code ec) {
      if (ec || self->sockets_closed) return;
      self->tick();
    });
  }

  void tick() {
    const std::int64_t now = Connection::now_us();
    if (!tcp_up) {
      return fail_transport("cannot connect to " + server_.str() + ": timed out after " +
                            std::to_string(session.options().handshake_timeout_us / 1000) + " ms");
    }
    if (close_deadline_us != 0) {
      if (!writing || now >= close_deadline_us) return close_sockets();
      return arm_timer(2000);
    }
    if (on_tick && session.streaming() && owner) on_tick(*owner, now);
    if (owner) owner->follow_redirect(now);
    session.advance(now);
    flush();
    if (session.closed()) return begin_close(now);
    arm_timer(0);
  }

  void read_tcp() {
    auto self = shared_from_this();
    tcp.async_read_some(asio::buffer(tcp_buf), [self](asio::error_code ec, std::size_t n) {
      if (self->sockets_closed) return;
      const std::int64_t now = Connection::now_us();
      if (ec) {
        self->session.on_transport_closed(
            ec == asio::error::eof
                ? "connection closed by the server"
                : "connection to " + self->server_.str() + " lost: " + ec.message(),
            now);
        return self->close_sockets();
      }
      self->session.on_tcp_bytes(std::span<const std::uint8_t>(self->tcp_buf.data(), n), now);
      self->open_udp();
      self->flush();
      if (self->session.closed()) return self->begin_close(now);
      self->read_tcp();
    });
  }

  void open_udp() {
    if (udp_up || session.udp_port() == 0) return;
    asio::error_code ec;
    udp.open(address.is_v6() ? asio::ip::udp::v6() : asio::ip::udp::v4(), ec);
    if (!ec) udp.connect({address, session.udp_port()}, ec);
    if (!ec) udp.non_blocking(true, ec);
    if (ec)
      return fail_transport("UDP to " + server_.host + ":" + std::to_string(session.udp_port()) +
                            ": " + ec.message());
    udp_up = true;
    read_udp();
  }

  void read_udp() {
    auto self = shared_from_this();
    udp.async_receive(asio::buffer(udp_buf), [self](asio::error_code ec, std::size_t n) {
      if (self->sockets_closed || ec == asio::error::operation_aborted) return;
      const std::int64_t now = Connection::now_us();
      if (!ec) {
        self->session.on_datagram(std::span<const std::uint8_t>(self->udp_buf.data(), n), now);
        self->flush();
      }
      // Connection refused on a connected UDP socket (ICMP): keep listening, TCP decides.
      self->read_udp();
    });
  }

  void flush() {
    if (sockets_closed || !tcp_up) return;
    auto bytes = session.take_tcp_bytes();
    if (!bytes.empty()) {
      queued_bytes += bytes.size();
      write_queue.push_back(std::move(bytes));
      if (queued_bytes > kMaxQueuedBytes) {
        session.on_transport_closed("send queue to the server over 4 MiB: server not reading",
                                    Connection::now_us());
        return close_sockets();
      }
      write_next();
    }
    if (udp_up) {
      for (auto& d : session.take_datagrams()) {
        asio::error_code ec;
        udp.send(asio::buffer(d), 0, ec);  // would_block or ICMP errors: a lost datagram
      }
    } else {
      (void)session.take_datagrams();  // none before Welcome gave the port
    }
  }

  void write_next() {
    if (writing || write_queue.empty() || sockets_closed) return;
    writing = true;
    auto self = shared_from_this();
    asio::async_write(tcp, asio::buffer(write_queue.front()),
                      [self](asio::error_code ec, std::size_t) {
                        self->writing = false;
                        if (self->sockets_closed) return;
                        self->queued_bytes -= self->write_queue.front().size();
                        self->write_queue.pop_front();
                        if (ec) {
                          self->session.on_transport_closed(
                              "connection to " + self->server_.str() + " lost: " + ec.message(),
                              Connection::now_us());
                          return self->close_sockets();
                        }
                        if (self->write_queue.empty() && self->close_deadline_us != 0) {
                          return self->close_sockets();
                        }
                        self->write_next();
                      });
  }

  void fail_transport(const std::string& reason) {
    session.on_transport_closed(reason, Connection::now_us());
    close_sockets();
  }

  // The session is closed: flush what it queued (a Bye), then close.
  void begin_close(std::int64_t now) {
    if (sockets_closed) return;
    if (!writing && write_queue.empty()) return close_sockets();
    if (close_deadline_us == 0) close_deadline_us = now + 500'000;
    arm_timer(2000);
  }

  void close_sockets() {
    if (sockets_closed) return;
    sockets_closed = true;
    if (owner) {  // the shown session (or one following a Redirect) ended: look up where to go
      asio::post(tcp.get_executor(), [o = owner, alive = owner->alive_] {
        if (*alive) o->lost();
      });
    }
    asio::error_code ec;
    timer.cancel();
    tcp.shutdown(asio::ip::tcp::socket::shutdown_both, ec);
    tcp.close(ec);
    udp.close(ec);
    write_queue.clear();
    queued_bytes = 0;
  }
};

namespace {

// GET /directory on one server, on the context, at most 1 s: the body, or "" (no answer, not
// 200).
struct DirectoryGet : std::enable_shared_from_this<DirectoryGet> {
  DirectoryGet(asio::io_context& io, std::function<void(std::string)> done)
      : sock(io), timer(io), done_(std::move(done)) {}
  asio::ip::tcp::socket sock;
  asio::steady_timer timer;
  std::string request, reply;
  std::array<char, 4096> buf{};
  std::function<void(std::string)> done_;

  void start(const ServerAddress& at) {
    asio::error_code ec;
    const auto address = asio::ip::make_address(at.host, ec);
    if (ec) return finish("");
    request = "GET /directory HTTP/1.1\r\nHost: " + at.host + "\r\nConnection: close\r\n\r\n";
    auto self = shared_from_this();
    timer.expires_after(1s);
    timer.async_wait([self](asio::error_code e) {
      if (!e) self->finish("");
    });
    sock.async_connect({address, at.port}, [self](asio::error_code e) {
      if (e) return self->finish("");
      asio::async_write(self->sock, asio::buffer(self->request),
                        [self](asio::error_code w, std::size_t) {
                          if (w) return self->finish("");
                          self->read();
                        });
    });
  }
  void read() {
    auto self = shared_from_this();
    sock.async_read_some(asio::buffer(buf), [self](asio::error_code e, std::size_t n) {
      self->reply.append(self->buf.data(), n);
      if (!e) return self->read();
      const auto body = self->reply.find("\r\n\r\n");
      const bool ok = self->reply.starts_with("HTTP/1.1 200") && body != std::string::npos;
      self->finish(ok ? self->reply.substr(body + 4) : "");
    });
  }
  void finish(std::string body) {
    if (!done_) return;
    asio::error_code ignored;
    timer.cancel();
    sock.close(ignored);
    auto done = std::move(done_);
    done_ = nullptr;
    done(std::move(body));
  }
};

// In a GET /directory body: the name listed for `address`, and where `name` is served now ("" when
// not listed or not serving).
struct Listing {
  std::string name_of_address, serving_at;
};
Listing read_listing(const std::string& body, const std::string& address, const std::string& name) {
  Listing out;
  const auto j = nlohmann::json::parse(body, nullptr, /*allow_exceptions=*/false);
  if (!j.is_object()) return out;
  for (const char* field : {"regions", "worlds"}) {
    if (!j.contains(field) || !j[field].is_array()) continue;
    for (const auto& e : j[field]) {
      if (!e.is_object() || !e.contains("name") || !e.contains("address")) continue;
      if (!e["name"].is_string() || !e["address"].is_string()) continue;
      const auto n = e["name"].get<std::string>(), a = e["address"].get<std::string>();
      const bool serving =
          e.contains("serving") && e["serving"].is_boolean() && e["serving"].get<bool>();
      if (a == address) out.name_of_address = n;
      if (n == name && serving) out.serving_at = a;
    }
  }
  return out;
}

}  // namespace

void Connection::set_directory(std::vector<ServerAddress> http_servers) {
  directory_ = std::move(http_servers);
}

void Connection::ask_directory(std::function<void(const std::string& json)> answer) {
  // Each server in turn until one answers.
  auto ask = std::make_shared<std::function<void(std::size_t)>>();
  *ask = [this, alive = alive_, answer = std::move(answer), ask](std::size_t i) {
    if (!*alive || i >= directory_.size()) {
      auto done = answer;  // *ask (this very lambda) is destroyed below: nothing of it after
      const bool live = *alive;
      *ask = nullptr;  // breaks the cycle
      if (live) done("");
      return;
    }
    auto get =
        std::make_shared<DirectoryGet>(io_->impl().io, [ask, i, alive, answer](std::string body) {
          if (!*alive || !body.empty()) {
            *ask = nullptr;  // breaks the cycle (this callback holds `ask` and `answer` still)
            if (*alive) answer(body);
            return;
          }
          if (*ask) (*ask)(i + 1);
        });
    get->start(directory_[i]);
  };
  (*ask)(0);
}

void Connection::learn_region() {
  asking_ = true;
  next_learn_us_ = now_us() + 1'000'000;  // again in a second if not listed yet
  ask_directory([this, alive = alive_, at = server_.str()](const std::string& body) {
    if (!*alive) return;
    asking_ = false;
    if (!body.empty() && at == server_.str()) region_ = read_listing(body, at, "").name_of_address;
    if (impl_->sockets_closed) lost();  // the server went while we asked (lost() waited)
  });
}

bool Connection::finding_region() const {
  return !directory_.empty() && !closing_ && directory_failure_.empty() &&
         (lookup_deadline_us_ != 0 || impl_->sockets_closed);
}

void Connection::lost() {
  if (closing_ || directory_.empty() || asking_ || !impl_->sockets_closed) return;
  if (lookup_deadline_us_ == 0) lookup_deadline_us_ = now_us() + 30'000'000;
  look_up(lookup_deadline_us_, server_.str());
}

// A quarter of a second first, then the directory: a server just killed is listed as serving
// until its heartbeat lapses, and connecting to it again fails at once (and comes back here).
void Connection::look_up(std::int64_t deadline_us, std::string lost_address) {
  asking_ = true;
  auto timer = std::make_shared<asio::steady_timer>(io_->impl().io, 250ms);
  timer->async_wait([this, alive = alive_, timer, deadline_us,
                     lost_address = std::move(lost_address)](asio::error_code) {
    if (!*alive) return;
    if (closing_) {
      asking_ = false;
      return;
    }
    ask_directory([this, alive, deadline_us, lost_address](const std::string& body) {
      if (!*alive) return;
      asking_ = false;
      if (closing_) return;
      if (region_.empty() && !body.empty()) {
        region_ = read_listing(body, lost_address, "").name_of_address;
      }
      const auto to = region_.empty() ? std::string{} : read_listing(body, "", region_).serving_at;
      if (auto address = ServerAddress::parse(to, "the directory's address");
          !to.empty() && address) {
        ClientOptions o = impl_->session.options();
        o.auth_token = auth_token_;
        auto fresh = std::make_shared<Impl>(io_->impl().io, *address, std::move(o), cache_);
        fresh->on_tick = std::move(impl_->on_tick);
        fresh->owner = this;
        impl_->owner = nullptr;
        impl_ = std::move(fresh);
        server_ = *address;
        reconnecting_ = true;  // counted once it streams
        impl_->start();
        return;
      }
      if (now_us() >= deadline_us) {
        directory_failure_ = "the connection to " + lost_address + " was lost and the directory (" +
                             directory_.front().str() + (directory_.size() > 1 ? ", ..." : "") +
                             ") named no server for " +
                             (region_.empty() ? "its region (not listed)" : "region " + region_) +
                             " within 30 s";
        return;
      }
      look_up(deadline_us, lost_address);
    });
  });
}

Connection::Connection(IoContext& io, ServerAddress server, ClientOptions options,
                       std::shared_ptr<MeshCache> cache)
    : io_(&io),
      server_(server),
      cache_(cache ? std::move(cache) : std::make_shared<MeshCache>()),
      impl_(std::make_shared<Impl>(io.impl().io, std::move(server), std::move(options), cache_)) {
  impl_->owner = this;
  auth_token_ = impl_->session.options().auth_token;
}

Connection::~Connection() {
  *alive_ = false;
  for (auto* impl : {&impl_, &next_}) {
    if (!*impl) continue;
    (*impl)->owner = nullptr;
    asio::post((*impl)->tcp.get_executor(), [i = *impl] { i->close_sockets(); });
    if (own_io_) (*impl)->close_sockets();
  }
  if (own_io_) own_io_->poll();  // the aborted handlers run and release their references
}

// Both sessions tick on this context; this runs from either one's tick.
void Connection::follow_redirect(std::int64_t now) {
  const ClientSession& shown = impl_->session;
  if (!directory_.empty() && shown.streaming()) {
    lookup_deadline_us_ = 0;
    if (reconnecting_) {
      reconnecting_ = false;
      ++directory_reconnects_;
      directory_failure_.clear();
    }
    if (region_.empty() && !asking_ && now >= next_learn_us_) learn_region();
  }
  const auto& target = shown.redirect();
  if (!next_ && target && followed_token_ != target->token && !shown.closed()) {
    followed_token_ = target->token;
    auto address = ServerAddress::parse(target->address, "Redirect.address");
    if (!address) {
      redirect_failure_ = address.error().message;
      return;
    }
    ClientOptions o = shown.options();
    o.auth_token = target->token;
    next_ = std::make_shared<Impl>(io_->impl().io, *address, std::move(o), cache_);
    next_->owner = this;
    next_->start();
  }
  if (!next_) return;
  ClientSession& incoming = next_->session;
  // The same head and hands on both servers while both stream.
  if (auto source = shown.pose_source()) {
    if (incoming.pose_source() != source && shown.pose_source_origin_us()) {
      incoming.continue_pose_source(source, *shown.pose_source_origin_us());
    }
  } else {
    incoming.set_head(shown.avatar_pose().head);
    incoming.set_hands(shown.avatar_pose().left, shown.avatar_pose().right);
  }
  incoming.continue_interpolation(shown);
  if (incoming.closed()) {
    redirect_failure_ =
        "following the Redirect to " + next_->server_.str() + ": " + incoming.close_reason();
    next_->owner = nullptr;
    next_.reset();
    return;
  }
  // Shown once its interpolation buffer is current at its render time: the buffer's newest
  // snapshot, plus the complete ticks since, which changed nothing (so pushed nothing);
  // without interpolation, once it has a complete snapshot.
  const auto newest = incoming.buffer().newest_server_time_us();
  const auto newest_tick = incoming.buffer().newest_tick();
  const auto latest = incoming.latest_tick();
  bool covered = false;
  if (newest && newest_tick && latest && *latest >= *newest_tick && incoming.rtt().samples() > 0) {
    const std::int64_t current = *newest + static_cast<std::int64_t>(*latest - *newest_tick) *
                                               1'000'000 /
                                               std::max<std::int64_t>(1, incoming.tick_rate());
    covered = current >= incoming.server_time(now) - incoming.interpolation_delay_us();
  }
  const bool warm =
      incoming.streaming() && (incoming.options().interpolate ? covered : latest.has_value());
  if (!warm) return;
  std::shared_ptr<Impl> old = std::move(impl_);
  impl_ = std::move(next_);
  impl_->on_tick = std::move(old->on_tick);
  server_ = impl_->server_;
  region_.clear();  // learnt again from the directory for the new server
  ++redirects_;
  redirect_failure_.clear();
  old->owner = nullptr;
  old->session.close("redirected to " + server_.str(), now);
  old->flush();
  old->begin_close(now);
}

void Connection::start() {
  auto impl = impl_;
  asio::post(impl_->tcp.get_executor(), [impl] { impl->start(); });
}

void Connection::poll(std::chrono::milliseconds d) {
  io_->run_for(d);
}

void Connection::close(const std::string& reason) {
  closing_ = true;
  if (next_) {
    next_->owner = nullptr;
    next_->session.close(reason, now_us());
    next_->flush();
    next_->begin_close(now_us());
    next_.reset();
  }
  impl_->session.close(reason, now_us());
  impl_->flush();
  impl_->begin_close(now_us());
  if (own_io_) {
    const auto deadline = std::chrono::steady_clock::now() + 600ms;
    while (!impl_->sockets_closed && std::chrono::steady_clock::now() < deadline) poll(5ms);
    impl_->close_sockets();
  }
}

bool Connection::closed() const {
  return impl_->sockets_closed && impl_->session.closed();
}
ClientSession& Connection::session() {
  return impl_->session;
}
const ClientSession& Connection::session() const {
  return impl_->session;
}
void Connection::set_on_tick(std::function<void(Connection&, std::int64_t)> fn) {
  impl_->on_tick = std::move(fn);
}

Result<std::unique_ptr<Connection>> Connection::connect(const ServerAddress& server,
                                                        ClientOptions options,
                                                        std::shared_ptr<MeshCache> cache) {
  auto io = std::make_unique<IoContext>();
  const auto timeout = std::chrono::microseconds(options.handshake_timeout_us) + 500ms;
  auto c = std::make_unique<Connection>(*io, server, std::move(options), std::move(cache));
  c->own_io_ = std::move(io);
  c->start();
  c->poll_until([&] { return c->session().streaming() || c->session().closed(); },
                std::chrono::duration_cast<std::chrono::milliseconds>(timeout));
  if (!c->session().streaming()) {
    std::string why = c->session().closed() ? c->session().close_reason()
                                            : "no answer from " + server.str() + " in time";
    return fail(why);
  }
  return c;
}

}  // namespace vw::client
