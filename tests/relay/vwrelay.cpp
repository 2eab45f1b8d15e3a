// vwrelay: a lossy relay on loopback for fault tests (this kernel has no `tc netem`). It forwards
// one TCP port and one UDP port to a server. UDP gets seeded loss, delay, jitter, reordering and
// duplication per direction (tests/netsim.hpp); TCP gets a fixed delay (order kept). Each client
// address gets its own upstream UDP socket, as a NAT would, since the server learns a client's
// UDP address from its datagrams. Bounded: exits after --duration seconds or on SIGINT/SIGTERM,
// printing its counts as one JSON line.
//
//   vwrelay --listen 127.0.0.2 --tcp-port 28777 --udp-port 28778 --server 127.0.0.1
//     --server-tcp-port 28777 --server-udp-port 28778 --loss 0.2 --delay-ms 100 --duration 60
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <deque>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include <CLI/CLI.hpp>
#include <asio.hpp>

#include "../netsim.hpp"

namespace {

using Bytes = std::vector<std::uint8_t>;
using asio::ip::tcp;
using asio::ip::udp;

std::uint64_t now_us() {
  return static_cast<std::uint64_t>(std::chrono::duration_cast<std::chrono::microseconds>(
                                        std::chrono::steady_clock::now().time_since_epoch())
                                        .count());
}

struct Options {
  std::string listen = "127.0.0.2", server = "127.0.0.1";
  std::uint16_t tcp_port = 0, udp_port = 0, server_tcp_port = 0, server_udp_port = 0;
  double loss = 0, duplicate = 0, reorder = 0;
  double delay_ms = 0, jitter_ms = 0, reorder_ms = 0, tcp_delay_ms = 0;
  std::uint64_t seed = 1;
  double duration = 60;
};

struct Counts {
  std::uint64_t flows = 0, tcp_connections = 0, tcp_bytes_up = 0, tcp_bytes_down = 0;
  vwtest::NetSimStats up, down;  // client -> server, server -> client
};

void add(vwtest::NetSimStats& to, const vwtest::NetSimStats& s) {
  to.sent += s.sent;
  to.lost += s.lost;
  to.duplicated += s.duplicated;
  to.delivered += s.delivered;
  to.overflowed += s.overflowed;
}

// One client's UDP flow: its address, its own upstream socket, a simulated link each way.
struct Flow {
  udp::endpoint client;
  udp::socket upstream;
  vwtest::NetSim up, down;
  std::array<std::uint8_t, 2048> buf{};
  Flow(asio::io_context& io, udp::endpoint c, const vwtest::NetSimConfig& u,
       const vwtest::NetSimConfig& d)
      : client(c), upstream(io), up(u), down(d) {}
};

// One TCP connection: bytes each way wait tcp_delay before they are written, in order.
struct Pipe : std::enable_shared_from_this<Pipe> {
  struct Side {
    tcp::socket socket;
    std::deque<std::pair<std::uint64_t, Bytes>> queue;  // due time, bytes to write here
    std::array<std::uint8_t, 16384> buf{};
    bool writing = false, eof = false;
    explicit Side(asio::io_context& io) : socket(io) {}
  };
  Side client, server;
  bool closed = false;
  explicit Pipe(asio::io_context& io) : client(io), server(io) {}
};

class Relay {
 public:
  Relay(asio::io_context& io, const Options& o)
      : io_(io),
        opt_(o),
        acceptor_(io, {asio::ip::make_address(o.listen), o.tcp_port}),
        downstream_(io, {asio::ip::make_address(o.listen), o.udp_port}),
        server_tcp_(asio::ip::make_address(o.server), o.server_tcp_port),
        server_udp_(asio::ip::make_address(o.server), o.server_udp_port),
        timer_(io) {
    link_.latency_us = static_cast<std::uint64_t>(o.delay_ms * 1000);
    link_.jitter_us = static_cast<std::uint64_t>(o.jitter_ms * 1000);
    link_.loss = o.loss;
    link_.duplicate = o.duplicate;
    link_.reorder = o.reorder;
    link_.reorder_delay_us = static_cast<std::uint64_t>(o.reorder_ms * 1000);
    accept();
    receive_downstream();
    tick();
  }

  Counts counts() const {
    Counts c = counts_;
    for (const auto& [ep, f] : flows_) {
      add(c.up, f->up.stats());
      add(c.down, f->down.stats());
    }
    return c;
  }
  // A 1 ms timer's handler is often already queued when stop() runs, and cancel() cannot take
  // it back: without the flag that tick re-arms the timer and io.run() never returns.
  void stop() {
    stopped_ = true;
    timer_.cancel();
    acceptor_.close();
    downstream_.close();
    for (auto& [ep, f] : flows_) f->upstream.close();
    for (auto& p : pipes_) close(*p);
  }

 private:
  void accept() {
    acceptor_.async_accept([this](asio::error_code ec, tcp::socket s) {
      if (ec || stopped_) return;
      auto p = std::make_shared<Pipe>(io_);
      p->client.socket = std::move(s);
      ++counts_.tcp_connections;
      pipes_.push_back(p);
      p->server.socket.async_connect(server_tcp_, [this, p](asio::error_code e) {
        if (e) return close(*p);
        read(p, p->client, p->server, counts_.tcp_bytes_up);
        read(p, p->server, p->client, counts_.tcp_bytes_down);
      });
      accept();
    });
  }

  void read(const std::shared_ptr<Pipe>& p, Pipe::Side& from, Pipe::Side& to,
            std::uint64_t& count) {
    from.socket.async_read_some(
        asio::buffer(from.buf), [this, p, &from, &to, &count](asio::error_code ec, std::size_t n) {
          if (ec) {
            to.eof = true;  // the other side is shut down once what is queued for it is written
            return;
          }
          count += n;
          to.queue.emplace_back(now_us() + static_cast<std::uint64_t>(opt_.tcp_delay_ms * 1000),
                                Bytes(from.buf.begin(), from.buf.begin() + static_cast<long>(n)));
          read(p, from, to, count);
        });
  }

  void flush(const std::shared_ptr<Pipe>& p, Pipe::Side& side, std::uint64_t now) {
    if (p->closed || side.writing) return;
    if (side.queue.empty()) {
      if (side.eof) close(*p);
      return;
    }
    if (side.queue.front().first > now) return;
    side.writing = true;
    asio::async_write(side.socket, asio::buffer(side.queue.front().second),
                      [this, p, &side](asio::error_code ec, std::size_t) {
                        side.writing = false;
                        side.queue.pop_front();
                        if (ec) close(*p);
                      });
  }

  void close(Pipe& p) {
    if (p.closed) return;
    p.closed = true;
    asio::error_code ec;
    p.client.socket.close(ec);
    p.server.socket.close(ec);
  }

  void receive_downstream() {
    downstream_.async_receive_from(
        asio::buffer(down_buf_), from_, [this](asio::error_code ec, std::size_t n) {
          if (ec || stopped_) return;
          Flow& f = flow(from_);
          f.up.send(Bytes(down_buf_.begin(), down_buf_.begin() + static_cast<long>(n)), now_us());
          receive_downstream();
        });
  }

  Flow& flow(const udp::endpoint& client) {
    auto it = flows_.find(client);
    if (it != flows_.end()) return *it->second;
    // Each flow's links get their own seeds, derived from --seed and the flow's number.
    auto up = link_, down = link_;
    up.seed = opt_.seed * 1'000'003 + 2 * counts_.flows;
    down.seed = up.seed + 1;
    ++counts_.flows;
    auto f = std::make_unique<Flow>(io_, client, up, down);
    f->upstream.open(server_udp_.protocol());
    f->upstream.bind({asio::ip::make_address(opt_.server), 0});
    f->upstream.connect(server_udp_);
    Flow& ref = *f;
    flows_.emplace(client, std::move(f));
    receive_upstream(ref);
    return ref;
  }

  void receive_upstream(Flow& f) {
    f.upstream.async_receive(asio::buffer(f.buf), [this, &f](asio::error_code ec, std::size_t n) {
      // ICMP port unreachable (the server is not up yet or gone) is an error to listen past.
      if (stopped_ || (ec && ec != asio::error::connection_refused)) return;
      if (!ec) f.down.send(Bytes(f.buf.begin(), f.buf.begin() + static_cast<long>(n)), now_us());
      receive_upstream(f);
    });
  }

  // Every millisecond: deliver what each link has due, write what each TCP pipe has due.
  void tick() {
    if (stopped_) return;
    const std::uint64_t now = now_us();
    asio::error_code ec;
    for (auto& [ep, f] : flows_) {
      for (auto& d : f->up.receive(now)) f->upstream.send(asio::buffer(d), 0, ec);
      for (auto& d : f->down.receive(now)) downstream_.send_to(asio::buffer(d), f->client, 0, ec);
    }
    for (auto& p : pipes_) {
      flush(p, p->server, now);
      flush(p, p->client, now);
    }
    std::erase_if(pipes_, [](const auto& p) {
      return p->closed && !p->client.writing && !p->server.writing;
    });
    timer_.expires_after(std::chrono::milliseconds(1));
    timer_.async_wait([this](asio::error_code e) {
      if (!e) tick();
    });
  }

  asio::io_context& io_;
  Options opt_;
  vwtest::NetSimConfig link_{};
  tcp::acceptor acceptor_;
  udp::socket downstream_;
  tcp::endpoint server_tcp_;
  udp::endpoint server_udp_;
  asio::steady_timer timer_;
  std::array<std::uint8_t, 2048> down_buf_{};
  udp::endpoint from_;
  std::map<udp::endpoint, std::unique_ptr<Flow>> flows_;
  std::vector<std::shared_ptr<Pipe>> pipes_;
  Counts counts_;
  bool stopped_ = false;
};

}  // namespace

int main(int argc, char** argv) {
  Options o;
  CLI::App app{"vwrelay: a lossy TCP + UDP relay on loopback for fault tests"};
  app.add_option("--listen", o.listen, "Address the relay listens on (default 127.0.0.2)");
  app.add_option("--tcp-port", o.tcp_port, "TCP port to listen on")->required();
  app.add_option("--udp-port", o.udp_port,
                 "UDP port to listen on: the server's UDP port, which Welcome names")
      ->required();
  app.add_option("--server", o.server, "The server's address (default 127.0.0.1)");
  app.add_option("--server-tcp-port", o.server_tcp_port, "The server's TCP port")->required();
  app.add_option("--server-udp-port", o.server_udp_port, "The server's UDP port")->required();
  app.add_option("--loss", o.loss, "UDP: probability a datagram is dropped (0..1)")
      ->check(CLI::Range(0.0, 1.0));
  app.add_option("--delay-ms", o.delay_ms, "UDP: one-way delay (ms)")
      ->check(CLI::Range(0.0, 10000.0));
  app.add_option("--jitter-ms", o.jitter_ms, "UDP: uniform extra delay up to this (ms)")
      ->check(CLI::Range(0.0, 10000.0));
  app.add_option("--reorder", o.reorder, "UDP: probability a datagram is held back (0..1)")
      ->check(CLI::Range(0.0, 1.0));
  app.add_option("--reorder-ms", o.reorder_ms, "UDP: how long a held-back datagram waits (ms)")
      ->check(CLI::Range(0.0, 10000.0));
  app.add_option("--duplicate", o.duplicate, "UDP: probability a datagram arrives twice (0..1)")
      ->check(CLI::Range(0.0, 1.0));
  app.add_option("--tcp-delay-ms", o.tcp_delay_ms, "TCP: one-way delay (ms)")
      ->check(CLI::Range(0.0, 10000.0));
  app.add_option("--seed", o.seed, "Seed of the loss, jitter, reordering and duplication");
  app.add_option("--duration", o.duration, "Seconds before the relay exits (default 60)")
      ->check(CLI::Range(0.1, 3600.0));
  CLI11_PARSE(app, argc, argv);

  asio::io_context io;
  std::unique_ptr<Relay> relay;
  try {
    relay = std::make_unique<Relay>(io, o);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "vwrelay: cannot listen on %s (TCP %u, UDP %u): %s\n", o.listen.c_str(),
                 o.tcp_port, o.udp_port, e.what());
    return 1;
  }
  std::printf("vwrelay: TCP %s:%u -> %s:%u, UDP %s:%u -> %s:%u\n", o.listen.c_str(), o.tcp_port,
              o.server.c_str(), o.server_tcp_port, o.listen.c_str(), o.udp_port, o.server.c_str(),
              o.server_udp_port);
  std::fflush(stdout);
  asio::signal_set signals(io, SIGINT, SIGTERM);
  asio::steady_timer end(io, std::chrono::milliseconds(static_cast<long>(o.duration * 1000)));
  const auto stop = [&] {
    signals.cancel();
    end.cancel();
    relay->stop();
  };
  signals.async_wait([&](asio::error_code ec, int) {
    if (!ec) stop();
  });
  end.async_wait([&](asio::error_code ec) {
    if (!ec) stop();
  });
  io.run();
  const Counts c = relay->counts();
  std::printf(
      "{\"flows\": %llu, \"tcp_connections\": %llu, \"tcp_bytes_up\": %llu, "
      "\"tcp_bytes_down\": %llu, \"udp_up\": {\"sent\": %llu, \"lost\": %llu, \"duplicated\": "
      "%llu, \"delivered\": %llu}, \"udp_down\": {\"sent\": %llu, \"lost\": %llu, "
      "\"duplicated\": %llu, \"delivered\": %llu}}\n",
      (unsigned long long)c.flows, (unsigned long long)c.tcp_connections,
      (unsigned long long)c.tcp_bytes_up, (unsigned long long)c.tcp_bytes_down,
      (unsigned long long)c.up.sent, (unsigned long long)c.up.lost,
      (unsigned long long)c.up.duplicated, (unsigned long long)c.up.delivered,
      (unsigned long long)c.down.sent, (unsigned long long)c.down.lost,
      (unsigned long long)c.down.duplicated, (unsigned long long)c.down.delivered);
  return 0;
}
