// The server's per-client protocol slot (net/slot.hpp): against the real ClientSession over the
// in-process network simulator (loss, reordering, duplication), and each refusal path by hand.
#include <cmath>
#include <cstdint>
#include <optional>
#include <string>
#include <unordered_map>
#include <utility>
#include <vector>

#include <gtest/gtest.h>

#include "netsim.hpp"
#include "test_channel.hpp"

#include "vw/client/session.hpp"
#include "vw/net/datagram.hpp"
#include "vw/net/frames.hpp"
#include "vw/net/pose_codec.hpp"
#include "vw/net/slot.hpp"
#include "vw/net/snapshot.hpp"
#include "vw/net/token.hpp"

namespace {

using namespace vw;
using vwtest::NetSim;
using vwtest::NetSimConfig;

constexpr const char* kServerName = "127.0.0.1:7777";

// What a slot wrote, kept for the test to deliver or inspect.
struct Outbox final : net::SlotSink {
  std::vector<std::vector<std::uint8_t>> frames;
  std::vector<std::pair<net::Address, std::vector<std::uint8_t>>> datagrams;
  int closes = 0;
  void send_frame(std::vector<std::uint8_t> frame) override { frames.push_back(std::move(frame)); }
  void send_datagram(const net::Address& to, std::vector<std::uint8_t> datagram) override {
    datagrams.emplace_back(to, std::move(datagram));
  }
  void close() override { ++closes; }
};

net::Address address(std::uint8_t last, std::uint16_t port) {
  net::Address a;
  a.address = {0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0xff, 0xff, 127, 0, 0, last};
  a.port = port;
  return a;
}

std::uint64_t micros(double s) {
  return static_cast<std::uint64_t>(s * 1e6);
}

// ---- A ServerSlot against a ClientSession over the simulated network -------------------------

// The server's side of the link: one slot and the little world logic a client needs to stream
// (Welcome, a catalogue of two moving bodies, their snapshots at 60 Hz).
class SimulatedLink {
 public:
  // `server_clock_s`: the server's clock when the client's reads 0 (their clocks differ).
  SimulatedLink(NetSimConfig udp, std::optional<net::AuthKey> key, std::uint64_t seed,
                bool tcp_only = false, double server_clock_s = 0)
      : key_(key),
        server_clock_s_(server_clock_s),
        slot_(budget_, counters_, out_, server_clock_s),
        client_(client_options(key, tcp_only)),
        up_tcp_({.latency_us = 30'000, .seed = seed}),
        down_tcp_({.latency_us = 30'000, .seed = seed + 1}),
        up_udp_(with_seed(udp, seed + 2)),
        down_udp_(with_seed(udp, seed + 3)) {
    client_.on_connected(0);
  }

  // Runs both ends for `seconds` of simulated time, in 2 ms steps.
  void run(double seconds, bool client_alive = true) {
    const std::uint64_t end = now_us_ + micros(seconds);
    for (; now_us_ < end; now_us_ += 2000) step(client_alive);
  }

  // The server's world runs at `factor` of real time (time dilation): its ticks come 1 / factor
  // as far apart, its clock (server_time_us) stays wall time.
  void set_time_dilation(float factor) {
    tick_period_us_ = static_cast<std::uint64_t>(16'667 / factor);
    sender_.set_time_dilation(factor);
  }
  // The next `n` connections are refused at accept as a full handshake pool refuses them; the
  // link, as a transport would, reconnects when the session says to.
  void refuse_joins(int n) { refusals_left_ = n; }
  std::int64_t server_now_us() const {
    return static_cast<std::int64_t>(now_us_) + static_cast<std::int64_t>(server_clock_s_ * 1e6);
  }

  void step(bool client_alive) {
    const double now = double(now_us_) * 1e-6 + server_clock_s_;
    const auto t_now = static_cast<std::int64_t>(now_us_);
    if (client_alive) {
      if (client_.retry_join(t_now)) client_.on_connected(t_now);
      client_.advance(t_now);
      if (auto b = client_.take_tcp_bytes(); !b.empty()) up_tcp_.send(std::move(b), now_us_);
      for (auto& d : client_.take_datagrams()) up_udp_.send(std::move(d), now_us_);
    }
    const net::SlotTime t{now, now, tick_};
    for (auto& chunk : up_tcp_.receive(now_us_)) {
      if (refusals_left_ > 0) {  // this connection's Hello: refused, the connection closed
        --refusals_left_;
        auto refusal = net::frame(net::build_error(
            proto::ErrorCode::ServerFull,
            "too many handshakes in progress from your address; retry shortly", true));
        ASSERT_TRUE(refusal);
        down_tcp_.send(std::move(*refusal), now_us_);
        continue;
      }
      ASSERT_TRUE(reader_.feed(chunk));
      while (auto f = reader_.pop()) {
        const std::vector<std::uint8_t> frame(f->begin(), f->end());
        handle(slot_.on_frame(frame, t));
      }
    }
    for (auto& d : up_udp_.receive(now_us_)) handle(slot_.on_datagram(d, client_address_, t));
    if (now_us_ >= next_tick_us_) {
      next_tick_us_ += tick_period_us_;
      ++tick_;
      if (slot_.active() && slot_.stream_open(now)) send_snapshot(now);
    }
    slot_.advance(now);
    for (auto& f : out_.frames) down_tcp_.send(std::move(f), now_us_);
    out_.frames.clear();
    for (auto& [to, d] : out_.datagrams) {
      EXPECT_EQ(to, client_address_);  // nothing ever goes to another address
      down_udp_.send(std::move(d), now_us_);
    }
    out_.datagrams.clear();
    if (client_alive) {
      for (auto& chunk : down_tcp_.receive(now_us_)) client_.on_tcp_bytes(chunk, t_now);
      for (auto& d : down_udp_.receive(now_us_)) client_.on_datagram(d, t_now);
    }
  }

  net::ServerSlot& slot() { return slot_; }
  client::ClientSession& client() { return client_; }
  const net::SlotCounters& counters() const { return counters_; }
  const NetSim& up_udp() const { return up_udp_; }
  const NetSim& down_udp() const { return down_udp_; }
  std::int64_t now_us() const { return static_cast<std::int64_t>(now_us_); }
  std::uint64_t inputs = 0, acks = 0, welcomes = 0, commands = 0;

 private:
  static NetSimConfig with_seed(NetSimConfig c, std::uint64_t seed) {
    c.seed = seed;
    return c;
  }
  static client::ClientOptions client_options(const std::optional<net::AuthKey>& key,
                                              bool tcp_only) {
    client::ClientOptions o;
    o.name = "sim";
    o.tcp_only = tcp_only;
    o.interpolate = false;
    if (key)
      o.auth_token = net::encode_token(*net::mint_token(*key, "alice", kServerName, 1000, 60));
    return o;
  }

  void handle(const net::SlotMessage& m) {
    if (m.ack != 0) {
      ++acks;
      sender_.acknowledge(m.ack);
    }
    if (!m) return;
    if (m.type == proto::Message::Hello) return welcome(*m.envelope->message_as_Hello());
    if (m.type == proto::Message::Input) ++inputs;
    if (m.type == proto::Message::Command) ++commands;
  }

  void welcome(const proto::Hello& hello) {
    net::SlotHandshake h;
    h.auth_key = key_ ? &*key_ : nullptr;
    h.server_names = names_;
    h.wall_unix = 1010;
    h.used_tokens = &used_tokens_;
    h.id_taken = [](std::uint64_t) { return false; };
    if (!slot_.accept(hello, h)) return;
    net::WelcomeInfo w;
    w.client_id = slot_.client_id();
    w.server_tick = tick_;
    w.udp_port = slot_.tcp_only() ? 0 : 7777;
    w.avatar_head = 3;
    w.avatar_left_hand = 4;
    w.avatar_right_hand = 5;
    w.codec.position_step = sc_.codec.position_step;
    w.codec.world_min = sc_.codec.world_min;
    w.codec.position_bits = sc_.codec.position_bits;
    w.codec.rotation_bits = sc_.codec.rotation_bits;
    ASSERT_TRUE(slot_.send(net::build_welcome(w)));
    std::vector<net::CatalogueEntryInfo> entries(2);
    for (std::uint32_t i = 0; i < 2; ++i) {
      entries[i].model_id = i + 1;
      entries[i].entity = i;
      entries[i].name = "body" + std::to_string(i);
      entries[i].pose = pose(i, 0);
    }
    ASSERT_TRUE(slot_.send(net::build_catalogue(tick_, entries)));
    slot_.activate();
    ++welcomes;
  }

  static Pose pose(std::uint32_t entity, double now) {
    return Pose{Quat::identity(),
                Vec3{float(entity), 1.0f, float(std::sin(now + entity))}};  // always moving
  }

  void send_snapshot(double now) {
    std::vector<net::EntityPose> poses;
    for (std::uint32_t i = 0; i < 2; ++i) poses.push_back({i, pose(i, now)});
    const bool tcp = slot_.tcp_only();
    auto parts = sender_.encode(tick_, micros(now), poses, tcp ? 16384 : net::kMaxDatagramPayload);
    ASSERT_TRUE(parts) << parts.error().message;
    for (const auto& p : *parts) {
      if (tcp) {
        ASSERT_TRUE(slot_.send(p));
      } else {
        ASSERT_TRUE(slot_.send_datagram(p, now).has_value());
      }
    }
  }

  std::optional<net::AuthKey> key_;
  double server_clock_s_ = 0;
  std::uint64_t tick_period_us_ = 16'667;
  int refusals_left_ = 0;
  std::vector<std::string> names_{kServerName};
  std::unordered_map<std::string, std::uint64_t> used_tokens_;
  net::ClientBudget budget_;
  net::SlotCounters counters_;
  Outbox out_;
  net::ServerSlot slot_{budget_, counters_, out_, 0.0};
  client::ClientSession client_;
  NetSim up_tcp_, down_tcp_, up_udp_, down_udp_;  // TCP: reliable and in order, only delayed
  net::FrameReader reader_{net::kMaxClientFrameBytes};
  net::SenderConfig sc_{.codec = net::default_codec()};
  net::SnapshotSender sender_{sc_};
  net::Address client_address_ = address(2, 40000);
  std::uint32_t tick_ = 0;
  std::uint64_t now_us_ = 0, next_tick_us_ = 0;
};

constexpr NetSimConfig kLossy{.latency_us = 30'000,
                              .jitter_us = 10'000,
                              .loss = 0.1,
                              .duplicate = 0.1,
                              .reorder = 0.1,
                              .reorder_delay_us = 40'000};

void expect_streams(SimulatedLink& link) {
  link.run(4.0);
  const auto& c = link.counters();
  ASSERT_TRUE(link.client().streaming())
      << client::state_name(link.client().state()) << ": " << link.client().close_reason();
  EXPECT_TRUE(link.slot().active());
  EXPECT_EQ(link.welcomes, 1u);
  EXPECT_EQ(c.dropped, 0u);
  // Address validation: one Challenge answered, the stream goes to the client's address.
  EXPECT_EQ(c.addresses_validated, 1u);
  ASSERT_TRUE(link.slot().udp_address());
  // Sealed frames both ways (Welcome, Catalogue down; Pings up, Pongs down), datagrams both ways.
  EXPECT_GE(c.frames_in, 1u);
  EXPECT_GT(link.client().stats().pongs, 0u);
  EXPECT_GT(link.client().stats().ticks_completed, 100u);  // of ~230 ticks, 10% lost
  EXPECT_GT(link.inputs, 100u);
  EXPECT_GT(link.acks, 50u);
  EXPECT_GT(link.slot().newest_ack(), 100u);
  // Duplicated datagrams are refused by each side's replay window, never passed on twice.
  EXPECT_GT(link.up_udp().stats().duplicated, 0u);
  EXPECT_GT(c.datagram_faults[std::size_t(net::DatagramFault::Replayed)] +
                c.datagram_faults[std::size_t(net::DatagramFault::TooOld)],
            0u);
  EXPECT_GT(link.client().stats().datagrams_rejected, 0u);
  EXPECT_EQ(c.datagram_faults[std::size_t(net::DatagramFault::BadTag)], 0u);
  // A Command goes up as a sealed frame and is passed on once.
  const auto frames = c.frames_in;
  ASSERT_TRUE(link.client().grab(proto::Hand::Right, 1, link.now_us()));
  link.run(0.2);
  EXPECT_EQ(c.frames_in, frames + 1);
  EXPECT_EQ(link.commands, 1u);
  EXPECT_EQ(c.frames_unauthentic, 0u);
}

TEST(ServerSlot, OpenServerStreamsToAClientSessionOverALossyLink) {
  SimulatedLink link(kLossy, std::nullopt, 11);
  expect_streams(link);
}

TEST(ServerSlot, ClosedServerStreamsToAClientSessionWithAToken) {
  SimulatedLink link(kLossy, net::AuthKey::random(), 23);
  expect_streams(link);
  EXPECT_EQ(link.slot().name(), "alice");  // the token's user, not Hello.client_name
}

// A join refused at accept because the handshake pool was full ("retry shortly") is tried again
// by the session itself, 0.25 s and then 0.5 s later, and the third connection streams.
TEST(ServerSlot, AClientSessionRetriesAJoinRefusedWithRetryShortly) {
  SimulatedLink link(kLossy, std::nullopt, 31);
  link.refuse_joins(2);
  link.run(0.2);
  EXPECT_TRUE(link.client().closed());
  ASSERT_TRUE(link.client().join_retry_at());
  EXPECT_NE(link.client().close_reason().find("retry shortly"), std::string::npos);
  link.run(0.2);  // 0.25 s after the refusal: a new connection, refused again
  EXPECT_EQ(link.client().join_attempts(), 1);
  EXPECT_TRUE(link.client().closed());
  expect_streams(link);
  EXPECT_EQ(link.client().join_attempts(), 2);
}

// What is retried and how often: only "retry shortly" refusals before Welcome, join_retries
// times, join_retry_us apart and doubling; then the refusal stands.
TEST(ServerSlot, AJoinIsRetriedOnlyWhenTheServerSaysRetryShortly) {
  const auto refuse = [](client::ClientSession& s, const char* why, std::int64_t now) {
    auto f = net::frame(net::build_error(proto::ErrorCode::ServerFull, why, true));
    ASSERT_TRUE(f);
    s.on_tcp_bytes(*f, now);
  };
  client::ClientOptions o;
  o.join_retries = 2;
  o.join_retry_us = 100'000;
  client::ClientSession s(o);
  s.on_connected(0);
  EXPECT_FALSE(s.take_tcp_bytes().empty());  // Hello
  refuse(s, "too many handshakes in progress; retry shortly", 1000);
  ASSERT_TRUE(s.join_retry_at());
  EXPECT_EQ(*s.join_retry_at(), 101'000);
  EXPECT_FALSE(s.retry_join(100'000));  // not yet
  ASSERT_TRUE(s.retry_join(101'000));
  EXPECT_EQ(s.state(), client::SessionState::Connecting);
  s.on_connected(101'000);
  EXPECT_FALSE(s.take_tcp_bytes().empty());  // a new Hello
  refuse(s, "too many handshakes in progress from your address; retry shortly", 102'000);
  ASSERT_TRUE(s.join_retry_at());
  EXPECT_EQ(*s.join_retry_at(), 302'000);  // doubled
  ASSERT_TRUE(s.retry_join(302'000));
  s.on_connected(302'000);
  refuse(s, "too many handshakes in progress; retry shortly", 303'000);
  EXPECT_FALSE(s.join_retry_at()) << "retried more than join_retries times";
  EXPECT_FALSE(s.retry_join(10'000'000));
  EXPECT_TRUE(s.closed());
  // Refusals that will not pass by themselves are not retried.
  client::ClientSession full(o);
  full.on_connected(0);
  refuse(full, "too many connections", 1000);
  EXPECT_TRUE(full.closed());
  EXPECT_FALSE(full.join_retry_at());
}

// Time dilation (docs/PROTOCOL.md, Snapshot.time_dilation): the world at 0.3x, its ticks 55 ms
// apart, but server_time_us stays wall time, so the client's clock estimate tracks the server's
// clock (1,000 s ahead of the client's here) without drifting, and pose ages are the link's
// latency, not the world's slower time.
TEST(ServerSlot, TheClientsServerClockDoesNotDriftWhenTheWorldIsDilated) {
  constexpr NetSimConfig kSteady{.latency_us = 30'000, .jitter_us = 2'000};
  SimulatedLink link(kSteady, std::nullopt, 41, false, 1000.0);
  link.set_time_dilation(0.3f);
  link.run(3.0);
  ASSERT_TRUE(link.client().streaming()) << link.client().close_reason();
  ASSERT_TRUE(link.client().rtt().has_sample());
  const auto error_us = [&] {
    return static_cast<double>(link.client().server_time(link.now_us()) - link.server_now_us());
  };
  const double early = error_us();
  link.run(10.0);
  const double late = error_us();
  EXPECT_LT(std::abs(early), 5'000) << early;
  EXPECT_LT(std::abs(late), 5'000) << late;
  EXPECT_LT(std::abs(late - early), 3'000) << "drifted from " << early << " to " << late << " us";
  const auto& age = link.client().stats().pose_age;
  EXPECT_GT(age.count(), 150u);  // 13 s at 18 ticks a second
  EXPECT_GT(age.percentile(50), 20.0);
  EXPECT_LT(age.percentile(50), 45.0) << "pose age p50 against a 30 ms link";
  RecordProperty("clock_error_us_early", std::to_string(early));
  RecordProperty("clock_error_us_late", std::to_string(late));
  RecordProperty("pose_age_p50_ms", std::to_string(age.percentile(50)));
}

// A client that vanishes: its acks stop first (they lag what it sends), so a UDP client times
// out on them; a TCP-only one on silence.
TEST(ServerSlot, AVanishedClientTimesOut) {
  for (const bool tcp_only : {false, true}) {
    SCOPED_TRACE(tcp_only ? "TCP only" : "UDP");
    SimulatedLink link(kLossy, std::nullopt, 31, tcp_only);
    link.run(2.0);
    ASSERT_TRUE(link.client().streaming());
    ASSERT_TRUE(link.slot().active());
    EXPECT_EQ(link.slot().tcp_only(), tcp_only);
    EXPECT_GT(link.slot().newest_ack(), 60u);
    link.run(9.5, /*client_alive=*/false);
    EXPECT_FALSE(link.slot().closed());  // 10 s is the budget's timeout
    link.run(1.0, /*client_alive=*/false);
    ASSERT_TRUE(link.slot().closed());
    EXPECT_EQ(link.slot().close_reason().code, proto::ErrorCode::Timeout);
    EXPECT_EQ(link.slot().close_reason().reason,
              tcp_only ? "nothing received for 10 s" : "no snapshot acknowledged for 10 s");
    EXPECT_TRUE(link.slot().close_reason().was_active);
    EXPECT_EQ(link.counters().dropped_by_code[std::size_t(proto::ErrorCode::Timeout)], 1u);
  }
}

// ---- Each path by hand: a test client's channel against one slot ------------------------------

class SlotTest : public ::testing::Test {
 protected:
  void make(const net::ClientBudget& b) { slot_.emplace(b, counters_, out_, 0.0); }
  net::ServerSlot& slot() {
    if (!slot_) make(budget_);
    return *slot_;
  }

  net::SlotMessage frame(std::span<const std::uint8_t> envelope, double now = 0.1) {
    const auto payload = channel_.payload(envelope);
    return slot().on_frame(payload, {now, now, 7});
  }
  // Sends Hello, accepts it, reads the Accept: sealed both ways from here.
  void join(const net::SlotHandshake& h = {}) {
    auto m = frame(channel_.hello({.client_name = "bob"}));
    ASSERT_TRUE(m);
    ASSERT_EQ(m.type, proto::Message::Hello);
    ASSERT_TRUE(slot().accept(*m.envelope->message_as_Hello(), h));
    ASSERT_EQ(messages(), std::vector<proto::Message>{proto::Message::Accept});
    ASSERT_TRUE(channel_.sealed());
    slot().activate();
  }
  std::vector<std::uint8_t> datagram(std::span<const std::uint8_t> envelope) {
    return *net::seal(channel_.keys().tx, net::Direction::ClientToServer, slot().client_id(),
                      client_sequence_++, envelope);
  }
  net::SlotMessage udp(std::span<const std::uint8_t> envelope, double now = 0.2,
                       const net::Address& from = address(9, 5000)) {
    const auto d = datagram(envelope);
    return slot().on_datagram(d, from, {now, now, 7});
  }
  // Validates `from`: a datagram, the Challenge it draws, the response.
  void validate(const net::Address& from = address(9, 5000), double now = 0.2) {
    udp(net::build_ping({}), now, from);
    ASSERT_EQ(out_.datagrams.size(), 1u);
    auto opened = net::open(channel_.keys().rx, net::Direction::ServerToClient,
                            out_.datagrams.back().second, &client_window_);
    ASSERT_TRUE(opened);
    auto env = net::open_message(opened->payload);
    ASSERT_TRUE(env);
    ASSERT_EQ((*env)->message_type(), proto::Message::Challenge);
    const std::uint64_t cookie = (*env)->message_as_Challenge()->cookie();
    out_.datagrams.clear();
    udp(net::build_challenge_response(cookie), now, from);
    ASSERT_EQ(slot().udp_address(), from);
  }
  // The message types of the frames the slot sent since the last call, opened.
  std::vector<proto::Message> messages() {
    std::vector<proto::Message> types;
    for (const auto& f : out_.frames) {
      auto plain = channel_.receive(std::span(f).subspan(net::kFrameHeaderBytes));
      if (!plain) {
        types.push_back(proto::Message::NONE);
        continue;
      }
      auto env = net::open_message(*plain);
      if (!env) continue;
      types.push_back((*env)->message_type());
      if ((*env)->message_type() == proto::Message::Error) {
        errors_.push_back((*env)->message_as_Error()->code());
      }
    }
    out_.frames.clear();
    return types;
  }
  // The fatal refusal: one Error{code}, the slot closed, counted by code.
  void expect_refused(proto::ErrorCode code, const std::string& reason_part = {}) {
    const auto types = messages();
    ASSERT_FALSE(types.empty());
    EXPECT_EQ(types.back(), proto::Message::Error);
    ASSERT_FALSE(errors_.empty());
    EXPECT_EQ(errors_.back(), code);
    EXPECT_TRUE(slot().closed());
    EXPECT_EQ(slot().close_reason().code, code);
    EXPECT_NE(slot().close_reason().reason.find(reason_part), std::string::npos)
        << slot().close_reason().reason;
    EXPECT_EQ(counters_.dropped_by_code[std::size_t(code)], 1u);
    EXPECT_EQ(out_.closes, 1);
  }
  static std::vector<std::uint8_t> input(std::uint32_t sequence, std::uint32_t ack = 0) {
    net::InputInfo in;
    in.sequence = sequence;
    in.ack_tick = ack;
    return net::build_input(in);
  }

  net::ClientBudget budget_;
  net::SlotCounters counters_;
  Outbox out_;
  std::optional<net::ServerSlot> slot_;
  vwtest::ClientChannel channel_;
  std::uint64_t client_sequence_ = 0;
  net::ReplayWindow client_window_;
  std::vector<proto::ErrorCode> errors_;
};

TEST_F(SlotTest, HelloTimesOut) {
  slot().advance(4.9);
  EXPECT_FALSE(slot().closed());
  slot().advance(5.1);
  expect_refused(proto::ErrorCode::Timeout, "no Hello within 5 s");
  EXPECT_FALSE(slot().close_reason().was_active);
}

TEST_F(SlotTest, TheFirstMessageMustBeHello) {
  frame(net::build_ping({}));
  expect_refused(proto::ErrorCode::Malformed, "the first message must be Hello, not Ping");
}

TEST_F(SlotTest, AServerMessageIsRefused) {
  frame(net::build_welcome({}));
  expect_refused(proto::ErrorCode::Malformed, "Welcome is a server message");
}

TEST_F(SlotTest, AnotherProtocolVersionIsRefused) {
  frame(channel_.hello({.protocol_version = net::kProtocolVersion + 1}));
  expect_refused(proto::ErrorCode::BadVersion, "this server speaks version 2");
}

TEST_F(SlotTest, AnOpenServerNeedsAKeyExchange) {
  auto m = frame(net::build_hello({.client_name = "nokey"}));
  ASSERT_TRUE(m);
  EXPECT_FALSE(slot().accept(*m.envelope->message_as_Hello(), {}));
  expect_refused(proto::ErrorCode::Unauthorised, "Hello.key_exchange");
}

TEST_F(SlotTest, AClosedServerRefusesMissingAndReplayedTokens) {
  const auto key = net::AuthKey::random();
  const std::vector<std::string> names{kServerName};
  std::unordered_map<std::string, std::uint64_t> used;
  net::SlotHandshake h;
  h.auth_key = &key;
  h.server_names = names;
  h.wall_unix = 1010;
  h.used_tokens = &used;
  {  // none
    auto m = frame(channel_.hello({}));
    ASSERT_TRUE(m);
    EXPECT_FALSE(slot().accept(*m.envelope->message_as_Hello(), h));
    expect_refused(proto::ErrorCode::Unauthorised);
    EXPECT_EQ(counters_.tokens_refused[std::size_t(net::TokenFault::Missing)], 1u);
  }
  const auto token = *net::mint_token(key, "carol", kServerName, 1000, 60);
  for (int attempt = 0; attempt < 2; ++attempt) {
    Outbox out;
    vwtest::ClientChannel channel;
    net::ServerSlot s(budget_, counters_, out, 0.0);
    const auto payload = channel.payload(channel.hello({}, token));
    auto m = s.on_frame(payload, {0.1, 0.1, 0});
    ASSERT_TRUE(m);
    EXPECT_EQ(s.accept(*m.envelope->message_as_Hello(), h), attempt == 0);
    if (attempt == 0) {
      EXPECT_EQ(s.client_id(), token.claims.client_id);
      EXPECT_EQ(s.name(), "carol");
    } else {
      EXPECT_EQ(s.close_reason().reason,
                "the connect token was already used; ask the backend for a new one");
    }
  }
  EXPECT_EQ(counters_.tokens_refused[std::size_t(net::TokenFault::Replayed)], 1u);
}

TEST_F(SlotTest, HelloTwiceIsRefused) {
  join();
  frame(channel_.hello({}));
  expect_refused(proto::ErrorCode::Malformed, "Hello sent twice");
}

TEST_F(SlotTest, AChangedSealedFrameIsRefused) {
  join();
  auto payload = channel_.payload(net::build_ping({}));
  payload[payload.size() / 2] ^= 0x40;
  slot().on_frame(payload, {0.1, 0.1, 0});
  EXPECT_EQ(counters_.frames_unauthentic, 1u);
  expect_refused(proto::ErrorCode::Malformed);
}

TEST_F(SlotTest, PingIsAnsweredWithinItsRateAndTheHoldTime) {
  budget_.ping_burst = 1;
  join();
  const auto payload = channel_.payload(net::build_ping({.client_time_us = 42}));
  slot().on_frame(payload, {1.0, 0.998, 9});
  ASSERT_EQ(out_.frames.size(), 1u);
  auto plain = channel_.receive(std::span(out_.frames[0]).subspan(net::kFrameHeaderBytes));
  ASSERT_TRUE(plain);
  const auto* pong = (*net::open_message(*plain))->message_as_Pong();
  ASSERT_NE(pong, nullptr);
  EXPECT_EQ(pong->client_time_us(), 42u);
  EXPECT_EQ(pong->server_tick(), 9u);
  EXPECT_NEAR(double(pong->server_hold_us()), 2000.0, 1.0);
  out_.frames.clear();
  frame(net::build_ping({}), 1.0);  // over the rate: unanswered, not fatal
  EXPECT_TRUE(out_.frames.empty());
  EXPECT_FALSE(slot().closed());
}

TEST_F(SlotTest, InputsOverTheirRateAreDroppedWithOneErrorASecond) {
  budget_.inputs_per_second = 5;
  budget_.input_burst = 5;
  join();
  int passed = 0;
  for (std::uint32_t i = 1; i <= 8; ++i) passed += frame(input(i), 1.0) ? 1 : 0;
  EXPECT_EQ(passed, 5);
  EXPECT_EQ(counters_.inputs_rate_limited, 3u);
  EXPECT_EQ(counters_.input_flood_errors, 1u);
  EXPECT_EQ(messages(), std::vector<proto::Message>{proto::Message::Error});
  EXPECT_EQ(errors_.back(), proto::ErrorCode::RateLimited);
  EXPECT_FALSE(slot().closed());
}

TEST_F(SlotTest, StaleInputsAreNotPassedOnButTheirAcksAre) {
  join();
  EXPECT_TRUE(frame(input(5)));
  auto m = frame(input(4, 12));
  EXPECT_FALSE(m);
  EXPECT_EQ(m.ack, 12u);
  EXPECT_EQ(counters_.inputs_stale, 1u);
  EXPECT_EQ(slot().input_sequence(), 5u);
  EXPECT_EQ(slot().newest_ack(), 12u);
}

TEST_F(SlotTest, CommandsOverTheirRateAreRefused) {
  budget_.commands_per_second = 2;
  budget_.command_burst = 2;
  join();
  EXPECT_TRUE(frame(net::build_command({.sequence = 1, .target = 5})));
  EXPECT_TRUE(frame(net::build_command({.sequence = 2, .target = 5})));
  EXPECT_FALSE(frame(net::build_command({.sequence = 3, .target = 5})));
  expect_refused(proto::ErrorCode::RateLimited, "more than 2 commands per second");
}

TEST_F(SlotTest, AMeshRequestForTooManyHashesIsRefused) {
  budget_.max_mesh_hashes = 2;
  join();
  const std::vector<std::uint64_t> hashes{1, 2, 3};
  frame(net::build_mesh_request(hashes));
  expect_refused(proto::ErrorCode::TooLarge, "at most 2 at once");
}

TEST_F(SlotTest, MeshRequestsOverTheirRateAreRefused) {
  budget_.mesh_request_burst = 1;
  join();
  const std::vector<std::uint64_t> hashes{1};
  EXPECT_TRUE(frame(net::build_mesh_request(hashes)));
  frame(net::build_mesh_request(hashes));
  expect_refused(proto::ErrorCode::RateLimited, "too many MeshRequests");
}

TEST_F(SlotTest, ByeClosesWithoutAnError) {
  join();
  frame(net::build_bye("done"));
  EXPECT_TRUE(slot().closed());
  EXPECT_TRUE(slot().close_reason().by_peer);
  EXPECT_EQ(slot().close_reason().reason, "Bye: done");
  EXPECT_TRUE(messages().empty());
  EXPECT_EQ(counters_.dropped, 0u);
}

TEST_F(SlotTest, MessagesOnTheWrongChannelAreCountedNotFatal) {
  join();
  frame(net::build_challenge_response(5));  // UDP only
  const std::vector<std::uint64_t> hashes{1};
  udp(net::build_mesh_request(hashes));  // TCP only
  udp(net::build_bye("by datagram"));    // TCP only: a replayed Bye must not end the session
  EXPECT_EQ(counters_.wrong_channel, 3u);
  EXPECT_FALSE(slot().closed());
}

TEST_F(SlotTest, AReplayedDatagramIsRefused) {
  join();
  const auto d = datagram(input(1));
  const net::Address from = address(9, 5000);
  EXPECT_TRUE(slot().on_datagram(d, from, {0.2, 0.2, 0}));
  EXPECT_FALSE(slot().on_datagram(d, from, {0.3, 0.3, 0}));
  EXPECT_EQ(counters_.datagram_faults[std::size_t(net::DatagramFault::Replayed)], 1u);
  EXPECT_EQ(counters_.inputs, 1u);
  EXPECT_FALSE(slot().closed());
}

TEST_F(SlotTest, DatagramsOverTheirRateAreRefused) {
  budget_.datagrams_per_second = 10;
  budget_.datagram_burst = 10;
  join();
  for (std::uint32_t i = 1; i <= 10; ++i) udp(input(i));
  EXPECT_FALSE(slot().closed());
  udp(input(11));
  expect_refused(proto::ErrorCode::RateLimited, "more than 10 datagrams per second");
}

TEST_F(SlotTest, NothingStreamsToAnAddressBeforeItAnswersTheChallenge) {
  join();
  EXPECT_FALSE(slot().stream_open(0.2));
  EXPECT_FALSE(*slot().send_datagram(net::build_ack(1), 0.2));  // no validated address
  udp(input(1));  // draws a Challenge to its source, and nothing else
  ASSERT_EQ(out_.datagrams.size(), 1u);
  EXPECT_EQ(counters_.challenges_sent, 1u);
  EXPECT_FALSE(slot().udp_address());
  udp(net::build_challenge_response(12345));  // the wrong cookie
  EXPECT_EQ(counters_.challenges_failed, 1u);
  EXPECT_FALSE(slot().udp_address());
  EXPECT_FALSE(slot().stream_open(0.2));
  out_.datagrams.clear();
  validate(address(9, 5000), 0.4);  // a Challenge at most every challenge_interval
  EXPECT_EQ(counters_.addresses_validated, 1u);
  EXPECT_TRUE(slot().stream_open(0.4));
  EXPECT_TRUE(*slot().send_datagram(net::build_ack(1), 0.4));
}

TEST_F(SlotTest, ANewSourceAddressIsChallengedAndNotStreamedTo) {
  join();
  validate(address(9, 5000));
  out_.datagrams.clear();
  udp(input(1), 0.3, address(66, 6666));  // the client's id from elsewhere: a spoofer, or NAT
  ASSERT_EQ(out_.datagrams.size(), 1u);
  EXPECT_EQ(out_.datagrams[0].first, address(66, 6666));  // the Challenge, nothing more
  out_.datagrams.clear();
  ASSERT_TRUE(*slot().send_datagram(net::build_ack(1), 0.3));
  EXPECT_EQ(out_.datagrams[0].first, address(9, 5000));  // the stream stays where it was
}

TEST_F(SlotTest, AStreamThatStopsAckingFallsToItsCreditAndTheFloorRate) {
  join();
  validate(address(9, 5000), 0.2);
  // Acking: snapshots every tick.
  EXPECT_TRUE(slot().stream_open(1.0));
  // No Ack for more than ack_grace: one snapshot a second, within 3x what the client sent.
  EXPECT_TRUE(slot().stream_open(1.5));
  EXPECT_FALSE(slot().stream_open(1.6));
  EXPECT_TRUE(slot().stream_open(2.6));
  const std::vector<std::uint8_t> big(1000, 0);
  int sent = 0;
  for (int i = 0; i < 10; ++i) sent += *slot().send_datagram(big, 2.6) ? 1 : 0;
  EXPECT_LT(sent, 10);
  EXPECT_GT(counters_.amplification_limited, 0u);
  // An Ack restores the stream.
  udp(net::build_ack(3), 2.7);
  EXPECT_TRUE(slot().acking(2.7));
  EXPECT_TRUE(*slot().send_datagram(big, 2.7));
}

TEST_F(SlotTest, AStreamThatIsNeverAckedTimesOut) {
  join();
  validate(address(9, 5000), 0.2);
  for (double t = 1; t <= 10.5; t += 1) {
    frame(net::build_ping({}), t);  // the TCP stream stays alive
    slot().advance(t);
  }
  slot().advance(10.3);
  expect_refused(proto::ErrorCode::Timeout, "no snapshot acknowledged for 10 s");
  EXPECT_TRUE(slot().close_reason().was_active);
}

TEST_F(SlotTest, TimeoutsComeFromTheBudget) {
  budget_.hello_timeout = 0.5;
  slot().advance(0.6);
  expect_refused(proto::ErrorCode::Timeout, "no Hello within 0.5 s");
}

}  // namespace
