#pragma once
// A small test client for the server over real loopback sockets: the protocol core (framing,
// sealed datagrams, SnapshotReceiver) plus Asio. Everything is bounded: every wait has a
// timeout, and I/O runs only inside poll() for the time it is given.
#include <chrono>
#include <cstdint>
#include <deque>
#include <map>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include <asio.hpp>

#include "test_channel.hpp"

#include "vw/geometry/pose.hpp"
#include "vw/net/datagram.hpp"
#include "vw/net/frames.hpp"
#include "vw/net/snapshot.hpp"

namespace vwtest {

using namespace std::chrono_literals;
using Ms = std::chrono::milliseconds;

struct Received {
  vw::proto::Message type = vw::proto::Message::NONE;
  std::vector<std::uint8_t> bytes;
  bool udp = false;
  const vw::proto::Envelope* envelope() const {
    return flatbuffers::GetRoot<vw::proto::Envelope>(bytes.data());
  }
};

struct CatalogueRow {
  std::uint32_t entity = 0;
  std::string name;
  vw::proto::ModelKind kind = vw::proto::ModelKind::Dynamic;
  std::uint64_t mesh_hash = 0;
  vw::Pose pose;
};

class TestClient {
 public:
  explicit TestClient(std::uint16_t tcp_port)
      : tcp_(io_), udp_(io_), reader_(vw::net::kMaxMeshesFrameBytes) {
    asio::error_code ec;
    const auto loopback = asio::ip::make_address_v4("127.0.0.1");
    tcp_.connect({loopback, tcp_port}, ec);
    connected_ = !ec;
    udp_.open(asio::ip::udp::v4(), ec);
    udp_.bind({loopback, 0}, ec);
    if (connected_) {
      tcp_.set_option(asio::ip::tcp::no_delay(true), ec);
      read_tcp();
    }
    read_udp();
  }
  ~TestClient() {
    asio::error_code ec;
    tcp_.close(ec);
    udp_.close(ec);
  }

  bool connected() const { return connected_; }
  bool closed() const { return closed_; }
  std::uint16_t udp_local_port() const { return udp_.local_endpoint().port(); }
  // Where raw datagrams go before (or without) a Welcome.
  void set_server_udp_port(std::uint16_t port) { udp_port_ = port; }

  // ---- sending ----
  void send_bytes(std::span<const std::uint8_t> bytes) {
    record(bytes);
    asio::error_code ec;
    asio::write(tcp_, asio::buffer(bytes.data(), bytes.size()), ec);
  }
  // Framed, and sealed once the server's Accept arrived.
  void send(const std::vector<std::uint8_t>& envelope) { send_bytes(channel_.frame(envelope)); }
  void send_raw_datagram(std::span<const std::uint8_t> bytes) {
    record(bytes);
    asio::error_code ec;
    udp_.send_to(asio::buffer(bytes.data(), bytes.size()), server_udp(), 0, ec);
  }
  std::vector<std::uint8_t> seal(std::span<const std::uint8_t> envelope) {
    auto sealed = vw::net::seal(channel_.keys().tx, vw::net::Direction::ClientToServer, client_id_,
                                send_sequence_++, envelope);
    return sealed ? *sealed : std::vector<std::uint8_t>{};
  }
  void send_udp(const std::vector<std::uint8_t>& envelope) { send_raw_datagram(seal(envelope)); }
  // Input over UDP (TCP when the session is TCP-only).
  void send_input(const vw::Pose& head, const vw::Pose& left, const vw::Pose& right) {
    vw::net::InputInfo in;
    in.sequence = ++input_sequence_;
    in.head = head;
    in.left_hand = left;
    in.right_hand = right;
    in.ack_tick = receiver_ ? receiver_->latest_complete_tick().value_or(0) : 0;
    const auto env = vw::net::build_input(in);
    if (tcp_only_) {
      send(env);
    } else {
      send_udp(env);
    }
  }

  // ---- the session ----
  // The Hello (a key agreement, or the token's private part).
  void hello(const std::string& name, bool tcp_only = false,
             const std::optional<vw::net::ConnectToken>& token = {}) {
    vw::net::HelloInfo h;
    h.client_name = name;
    h.tcp_only = tcp_only;
    send(channel_.hello(h, token));
  }
  // Hello -> Accept -> Welcome -> Catalogue; then a UDP Ping, so that the server challenges our
  // address (answered by poll()) and streams to it.
  bool join(const std::string& name, bool tcp_only = false, Ms timeout = 5000ms,
            const std::optional<vw::net::ConnectToken>& token = {}) {
    hello(name, tcp_only, token);
    auto w = wait_for(vw::proto::Message::Welcome, timeout);
    if (!w) return false;
    const auto* welcome = w->envelope()->message_as_Welcome();
    client_id_ = welcome->client_id();
    udp_port_ = welcome->udp_port();
    tcp_only_ = udp_port_ == 0;
    avatar_ = {welcome->avatar_head(), welcome->avatar_left_hand(), welcome->avatar_right_hand()};
    spawn_ = vw::net::from_proto(*welcome->spawn());
    auto codec = vw::net::codec_from_welcome(*welcome);
    if (!codec) return false;
    vw::net::ReceiverConfig rc;
    rc.codec = *codec;
    receiver_.emplace(rc);
    if (!wait_for(vw::proto::Message::Catalogue, timeout)) return false;
    if (!tcp_only_) send_udp(vw::net::build_ping({.client_time_us = 1}));
    return true;
  }

  // Runs I/O for `d`: frames and datagrams are opened, snapshots applied (and acked), the rest
  // kept for wait_for().
  void poll(Ms d) {
    io_.restart();
    io_.run_for(d);
  }

  // The first message of `type` received (waiting at most `timeout`), removed from the queue.
  std::optional<Received> wait_for(vw::proto::Message type, Ms timeout = 3000ms) {
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    for (;;) {
      for (auto it = received_.begin(); it != received_.end(); ++it) {
        if (it->type == type) {
          Received r = std::move(*it);
          received_.erase(it);
          return r;
        }
      }
      if (std::chrono::steady_clock::now() >= deadline) return std::nullopt;
      if (closed_ && received_.empty()) {
        poll(5ms);
        if (received_.empty()) return std::nullopt;
      }
      poll(10ms);
    }
  }
  bool wait_closed(Ms timeout = 5000ms) {
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    while (!closed_ && std::chrono::steady_clock::now() < deadline) poll(10ms);
    return closed_;
  }
  // Polls until `pred()` holds or the time is up.
  template <class Pred>
  bool poll_until(Pred pred, Ms timeout) {
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    while (!pred()) {
      if (std::chrono::steady_clock::now() >= deadline) return false;
      poll(10ms);
    }
    return true;
  }

  // ---- what we know ----
  std::uint64_t client_id() const { return client_id_; }
  const std::map<std::uint64_t, CatalogueRow>& catalogue() const { return catalogue_; }
  std::optional<std::uint64_t> find(const std::string& name) const {
    for (const auto& [id, row] : catalogue_) {
      if (row.name == name) return id;
    }
    return std::nullopt;
  }
  // The newest pose from snapshots (nullopt until one carried the model).
  std::optional<vw::Pose> pose(std::uint64_t model_id) const {
    auto it = catalogue_.find(model_id);
    if (it == catalogue_.end() || !receiver_) return std::nullopt;
    return receiver_->pose(it->second.entity);
  }
  std::uint64_t snapshots_completed() const { return receiver_ ? receiver_->stats().completed : 0; }
  std::uint64_t datagram_snapshots() const { return udp_snapshots_; }
  float last_time_dilation() const { return last_time_dilation_; }  // the last Snapshot's
  const std::array<std::uint64_t, 3>& avatar() const { return avatar_; }
  const vw::Pose& spawn() const { return spawn_; }
  std::deque<Received>& received() { return received_; }
  ClientChannel& channel() { return channel_; }
  // Address validation: answer the server's Challenges (on by default).
  void answer_challenges(bool on) { answer_challenges_ = on; }
  std::uint64_t challenges() const { return challenges_; }
  std::uint64_t unauthentic_frames() const { return unauthentic_; }
  // Acknowledge complete snapshot ticks (on by default).
  void acks(bool on) { acks_ = on; }
  // Every byte this client sent and received, TCP and UDP: what an on-path observer sees.
  const std::vector<std::uint8_t>& wire() const { return wire_; }

 private:
  asio::ip::udp::endpoint server_udp() const {
    return {asio::ip::make_address_v4("127.0.0.1"), udp_port_};
  }

  void read_tcp() {
    tcp_.async_read_some(asio::buffer(tcp_buf_), [this](asio::error_code ec, std::size_t n) {
      if (ec) {
        closed_ = true;  // and close our end, as a client does on the server's FIN
        asio::error_code ignored;
        tcp_.close(ignored);
        return;
      }
      record(std::span<const std::uint8_t>(tcp_buf_.data(), n));
      if (!reader_.feed(std::span<const std::uint8_t>(tcp_buf_.data(), n))) {
        closed_ = true;
        return;
      }
      while (auto payload = reader_.pop()) {
        auto envelope = channel_.receive(*payload);
        if (!envelope) {
          ++unauthentic_;  // a sealed frame that does not open: the stream is not the server's
          continue;
        }
        on_envelope(std::move(*envelope), false);
      }
      read_tcp();
    });
  }

  void read_udp() {
    udp_.async_receive_from(
        asio::buffer(udp_buf_), udp_from_, [this](asio::error_code ec, std::size_t n) {
          if (ec == asio::error::operation_aborted) return;
          if (!ec) {
            record(std::span<const std::uint8_t>(udp_buf_.data(), n));
            auto opened =
                vw::net::open(channel_.keys().rx, vw::net::Direction::ServerToClient,
                              std::span<const std::uint8_t>(udp_buf_.data(), n), &window_);
            if (opened) on_envelope(std::move(opened->payload), true);
          }
          read_udp();
        });
  }

  void on_envelope(std::vector<std::uint8_t> bytes, bool udp) {
    auto env = vw::net::open_message(bytes);
    if (!env) {
      ++malformed_;
      return;
    }
    const auto type = (*env)->message_type();
    if (type == vw::proto::Message::Challenge && udp && answer_challenges_) {
      ++challenges_;
      send_udp(vw::net::build_challenge_response((*env)->message_as_Challenge()->cookie()));
    }
    if (type == vw::proto::Message::Snapshot) {
      if (!receiver_) return;
      if (udp) ++udp_snapshots_;
      last_time_dilation_ = (*env)->message_as_Snapshot()->time_dilation();
      const auto before = receiver_->latest_complete_tick();
      receiver_->apply(*(*env)->message_as_Snapshot());
      const auto after = receiver_->latest_complete_tick();
      if (after && after != before && acks_) {
        const auto ack = vw::net::build_ack(*after);
        if (tcp_only_) {
          send(ack);
        } else {
          send_udp(ack);
        }
      }
      return;
    }
    if (type == vw::proto::Message::Catalogue) {
      const auto* c = (*env)->message_as_Catalogue();
      if (c->entries()) {
        for (const auto* e : *c->entries()) {
          catalogue_[e->model_id()] = {e->entity(), e->name() ? e->name()->str() : "", e->kind(),
                                       e->mesh_hash(), vw::net::from_proto(*e->pose())};
        }
      }
      if (c->removed()) {
        for (std::uint64_t id : *c->removed()) catalogue_.erase(id);
      }
    }
    if (received_.size() < 10000) received_.push_back({type, std::move(bytes), udp});
  }

  asio::io_context io_;
  asio::ip::tcp::socket tcp_;
  asio::ip::udp::socket udp_;
  asio::ip::udp::endpoint udp_from_;
  std::array<std::uint8_t, 65536> tcp_buf_{};
  std::array<std::uint8_t, 65536> udp_buf_{};
  vw::net::FrameReader reader_;
  bool connected_ = false, closed_ = false, tcp_only_ = false;

  std::uint64_t client_id_ = 0;
  void record(std::span<const std::uint8_t> b) {
    if (wire_.size() < (8u << 20)) wire_.insert(wire_.end(), b.begin(), b.end());
  }

  ClientChannel channel_;
  std::vector<std::uint8_t> wire_;
  bool answer_challenges_ = true, acks_ = true;
  std::uint64_t challenges_ = 0, unauthentic_ = 0;
  vw::net::ReplayWindow window_;
  std::uint64_t send_sequence_ = 0;
  std::uint32_t input_sequence_ = 0;
  std::uint16_t udp_port_ = 0;
  std::array<std::uint64_t, 3> avatar_{};
  vw::Pose spawn_;
  std::optional<vw::net::SnapshotReceiver> receiver_;
  std::map<std::uint64_t, CatalogueRow> catalogue_;
  std::deque<Received> received_;
  std::uint64_t udp_snapshots_ = 0, malformed_ = 0;
  float last_time_dilation_ = 1.0f;
};

}  // namespace vwtest
