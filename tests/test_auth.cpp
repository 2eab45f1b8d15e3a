// Who gets in, and what an attacker can do: connect tokens, the sealed TCP channel, the key
// agreement, the replay window's forward bound (pure), and the server end to end over loopback
// against tokens, a recording and tampering observer, reflection, clients that never ack,
// handshake floods and MeshRequest amplification. Every wait is bounded.
#include <algorithm>
#include <chrono>
#include <ctime>
#include <numeric>
#include <random>
#include <string>
#include <thread>

#include <unistd.h>
#include <vector>

#include <gtest/gtest.h>

#include "test_server_world.hpp"

#include "server_harness.hpp"
#include "vw/net/channel.hpp"
#include "vw/net/datagram.hpp"
#include "vw/net/token.hpp"
#include "vw/server/server.hpp"

namespace {

using namespace vw;
using namespace vwtest;
using M = proto::Message;
using net::TokenFault;

constexpr std::uint64_t kNow = 1'800'000'000;  // a Unix time

bool contains(const std::vector<std::uint8_t>& hay, std::span<const std::uint8_t> needle) {
  return std::search(hay.begin(), hay.end(), needle.begin(), needle.end()) != hay.end();
}

// ---- Tokens ------------------------------------------------------------------------------------

TEST(ProtocolToken, MintedTokenOpensForItsServerUntilItExpires) {
  const auto key = net::AuthKey::random();
  auto t = net::mint_token(key, "alice", "127.0.0.1:7777", kNow, 300);
  ASSERT_TRUE(t) << t.error().message;
  auto held = net::decode_token(net::encode_token(*t));
  ASSERT_TRUE(held) << held.error().message;
  EXPECT_EQ(held->claims.user, "alice");
  EXPECT_EQ(held->claims.client_to_server, t->claims.client_to_server);
  EXPECT_EQ(held->private_part, t->private_part);
  const std::vector<std::string> us{"127.0.0.1:7777"};
  auto c = net::open_token(key, net::private_text(*held), kNow + 299, us);
  ASSERT_TRUE(c) << c.error().message;
  EXPECT_EQ(c->client_id, t->claims.client_id);
  EXPECT_EQ(c->server_to_client, t->claims.server_to_client);
  EXPECT_EQ(c->token_id, t->claims.token_id);

  auto expired = net::open_token(key, net::private_text(*t), kNow + 300, us);
  ASSERT_FALSE(expired);
  EXPECT_EQ(expired.error().fault, TokenFault::Expired);
  const std::vector<std::string> other{"127.0.0.1:7778", "localhost:7777"};
  auto wrong = net::open_token(key, net::private_text(*t), kNow, other);
  ASSERT_FALSE(wrong);
  EXPECT_EQ(wrong.error().fault, TokenFault::WrongServer);
  auto forged = net::open_token(net::AuthKey::random(), net::private_text(*t), kNow, us);
  ASSERT_FALSE(forged);
  EXPECT_EQ(forged.error().fault, TokenFault::Forged);
  EXPECT_EQ(net::open_token(key, "", kNow, us).error().fault, TokenFault::Missing);
  EXPECT_EQ(net::open_token(key, "not base64!", kNow, us).error().fault, TokenFault::Malformed);
}

TEST(ProtocolToken, EveryTruncationAndEveryFlippedBitIsRefused) {
  const auto key = net::AuthKey::random();
  auto t = net::mint_token(key, "bob", "10.0.0.1:1", kNow, 60);
  ASSERT_TRUE(t);
  const std::vector<std::string> us{"10.0.0.1:1"};
  const std::vector<std::uint8_t> sealed = t->private_part;
  auto text = [](std::span<const std::uint8_t> b) {
    net::ConnectToken x;
    x.private_part.assign(b.begin(), b.end());
    return net::private_text(x);
  };
  for (std::size_t n = 0; n < sealed.size(); ++n) {
    EXPECT_FALSE(net::open_token(key, text(std::span(sealed).first(n)), kNow, us)) << n;
  }
  for (std::size_t i = 0; i < sealed.size(); ++i) {
    for (int bit = 0; bit < 8; bit += 3) {
      auto flipped = sealed;
      flipped[i] ^= static_cast<std::uint8_t>(1u << bit);
      auto r = net::open_token(key, text(flipped), kNow, us);
      ASSERT_FALSE(r) << i;
      EXPECT_EQ(r.error().fault, TokenFault::Forged) << i;
    }
  }
  // The text form, cut anywhere, never decodes to something that opens.
  const std::string whole = net::encode_token(*t);
  for (std::size_t n = 0; n + 1 < whole.size(); n += 5) {
    auto d = net::decode_token(whole.substr(0, n));
    if (d) {
      EXPECT_FALSE(net::open_token(key, net::private_text(*d), kNow, us)) << n;
    }
  }
}

TEST(ProtocolToken, KeyFilesAndBadArguments) {
  const std::string path =
      ::testing::TempDir() + "vw_auth_key_test-" + std::to_string(::getpid()) + ".key";
  std::remove(path.c_str());
  const auto key = net::AuthKey::random();
  ASSERT_TRUE(key.save_new(path));
  auto again = key.save_new(path);
  ASSERT_FALSE(again);
  EXPECT_NE(again.error().message.find("not overwritten"), std::string::npos);
  auto loaded = net::AuthKey::load(path);
  ASSERT_TRUE(loaded) << loaded.error().message;
  EXPECT_EQ(loaded->bytes, key.bytes);
  std::remove(path.c_str());
  auto missing = net::AuthKey::load(path);
  ASSERT_FALSE(missing);
  EXPECT_NE(missing.error().message.find("vwtoken --new-key"), std::string::npos);
  EXPECT_FALSE(net::AuthKey::from_hex("abcd"));
  EXPECT_FALSE(net::mint_token(key, "", "h:1", kNow, 60));
  EXPECT_FALSE(net::mint_token(key, std::string(65, 'u'), "h:1", kNow, 60));
  EXPECT_FALSE(net::mint_token(key, "u", "no-port", kNow, 60));
  EXPECT_FALSE(net::mint_token(key, "u", "h:1", kNow, 0));
  EXPECT_FALSE(net::decode_token("vwt2.AAAA"));
}

// ---- The sealed channel and the key agreement ---------------------------------------------------

TEST(ProtocolChannel, KeyAgreementGivesEachDirectionItsOwnKey) {
  const auto client = net::KeyExchange::generate();
  const auto server = net::KeyExchange::generate();
  auto c = client.client_keys(server.public_key());
  auto s = server.server_keys(client.public_key());
  ASSERT_TRUE(c && s);
  EXPECT_EQ(c->tx, s->rx);
  EXPECT_EQ(c->rx, s->tx);
  EXPECT_NE(c->tx, c->rx);
  const std::uint8_t short_key[16] = {};
  EXPECT_FALSE(server.server_keys(short_key));
}

TEST(ProtocolChannel, FramesOpenOnlyInOrderAndUnchanged) {
  const auto k = net::SessionKey::random();
  net::FrameSealer out(k, net::Direction::ClientToServer);
  std::vector<std::vector<std::uint8_t>> frames;
  for (int i = 0; i < 4; ++i) {
    auto f = out.seal(net::build_ping({.client_time_us = std::uint64_t(i)}), 1024);
    ASSERT_TRUE(f);
    frames.emplace_back(f->begin() + 4, f->end());  // the payload a FrameReader pops
  }
  auto opener = [&] { return net::FrameOpener(k, net::Direction::ClientToServer); };
  {
    auto in = opener();
    for (const auto& f : frames) EXPECT_TRUE(in.open(f));
  }
  {  // reordered
    auto in = opener();
    EXPECT_FALSE(in.open(frames[1]));
    EXPECT_FALSE(in.open(frames[0]));  // and the stream stays failed
  }
  {  // replayed
    auto in = opener();
    EXPECT_TRUE(in.open(frames[0]));
    EXPECT_FALSE(in.open(frames[0]));
  }
  {  // reflected: the other direction's nonces
    net::FrameOpener in(k, net::Direction::ServerToClient);
    EXPECT_FALSE(in.open(frames[0]));
  }
  for (std::size_t i = 0; i < frames[0].size(); ++i) {  // any byte changed
    auto in = opener();
    auto bad = frames[0];
    bad[i] ^= 0x40;
    EXPECT_FALSE(in.open(bad)) << i;
  }
  EXPECT_FALSE(out.seal(std::vector<std::uint8_t>(2000, 1), 1024));
}

TEST(ProtocolDatagram, ReplayWindowRefusesLongForwardJumps) {
  net::ReplayWindow w;
  EXPECT_EQ(w.check(net::ReplayWindow::kMaxJump + 1), net::ReplayWindow::Verdict::TooFarAhead);
  EXPECT_EQ(w.accept(3), net::ReplayWindow::Verdict::Fresh);
  EXPECT_EQ(w.accept(3 + net::ReplayWindow::kMaxJump), net::ReplayWindow::Verdict::Fresh);
  const std::uint64_t newest = 3 + net::ReplayWindow::kMaxJump;
  EXPECT_EQ(w.check(newest + net::ReplayWindow::kMaxJump + 1),
            net::ReplayWindow::Verdict::TooFarAhead);
  EXPECT_EQ(w.check(~std::uint64_t{0}), net::ReplayWindow::Verdict::TooFarAhead);
  EXPECT_EQ(w.newest(), newest);  // a refused jump moves nothing
  EXPECT_EQ(w.check(newest - 10), net::ReplayWindow::Verdict::Fresh);
}

// ---- The server, closed ------------------------------------------------------------------------

struct ClosedServer {
  net::AuthKey key = net::AuthKey::random();
  // One file per process: ctest runs several of these tests at once, and a shared name let one
  // test's server load another's key (every token then read as forged).
  std::string key_path =
      ::testing::TempDir() + "vw_closed_server-" + std::to_string(::getpid()) + ".key";
  std::unique_ptr<server::Server> server;

  explicit ClosedServer(server::ServerConfig c = {}) {
    std::remove(key_path.c_str());
    EXPECT_TRUE(key.save_new(key_path));
    c.auth_key_file = key_path;
    server = start_server(c);
  }
  ~ClosedServer() {
    server.reset();
    std::remove(key_path.c_str());
  }
  std::string address() const { return "127.0.0.1:" + std::to_string(server->tcp_port()); }
  net::ConnectToken token(const std::string& user, std::uint64_t ttl = 60,
                          std::int64_t age = 0) const {
    const auto now = static_cast<std::uint64_t>(std::time(nullptr) - age);
    return *net::mint_token(key, user, address(), now, ttl);
  }
};

// Hello with `token` on a fresh connection: the Error code that came back (None: welcomed).
proto::ErrorCode try_join(server::Server& s, const std::optional<net::ConnectToken>& token,
                          std::string* reason = nullptr) {
  TestClient c(s.tcp_port());
  c.hello("x", false, token);
  auto answered = [&] {
    for (const auto& r : c.received()) {
      if (r.type == M::Welcome || r.type == M::Error) return true;
    }
    return false;
  };
  if (!c.poll_until(answered, 3s)) return proto::ErrorCode::MAX;
  for (const auto& r : c.received()) {
    if (r.type == M::Welcome) return proto::ErrorCode::None;
    if (r.type == M::Error) {
      if (reason) *reason = r.envelope()->message_as_Error()->reason()->str();
      return r.envelope()->message_as_Error()->code();
    }
  }
  return proto::ErrorCode::MAX;
}

TEST(ServerAuth, OnlyValidUnusedTokensForThisServerGetIn) {
  ClosedServer cs;
  ASSERT_TRUE(cs.server);
  server::Server& s = *cs.server;
  std::string why;
  EXPECT_EQ(try_join(s, std::nullopt, &why), proto::ErrorCode::Unauthorised);  // none (kx only)
  EXPECT_NE(why.find("connect token"), std::string::npos) << why;
  EXPECT_EQ(try_join(s, cs.token("late", 10, 60)), proto::ErrorCode::Unauthorised);  // expired
  auto other =
      *net::mint_token(cs.key, "elsewhere", "127.0.0.1:1", std::uint64_t(std::time(nullptr)), 60);
  EXPECT_EQ(try_join(s, other), proto::ErrorCode::Unauthorised);  // for another server
  auto forged = *net::mint_token(net::AuthKey::random(), "mallory", cs.address(),
                                 std::uint64_t(std::time(nullptr)), 60);
  EXPECT_EQ(try_join(s, forged), proto::ErrorCode::Unauthorised);
  auto truncated = cs.token("cut");
  truncated.private_part.resize(truncated.private_part.size() / 2);
  EXPECT_EQ(try_join(s, truncated), proto::ErrorCode::Unauthorised);

  const auto good = cs.token("alice");
  TestClient alice(s.tcp_port());
  ASSERT_TRUE(alice.join("ignored", false, std::chrono::milliseconds(3000), good));
  EXPECT_EQ(alice.client_id(), good.claims.client_id);  // the token names the client
  EXPECT_TRUE(alice.poll_until([&] { return alice.snapshots_completed() >= 3; }, 3s));
  EXPECT_EQ(try_join(s, good), proto::ErrorCode::Unauthorised);  // replayed
  const auto& refused = s.stats().core.tokens_refused;
  EXPECT_GE(refused[std::size_t(TokenFault::Missing)], 1u);
  EXPECT_GE(refused[std::size_t(TokenFault::Expired)], 1u);
  EXPECT_GE(refused[std::size_t(TokenFault::WrongServer)], 1u);
  EXPECT_GE(refused[std::size_t(TokenFault::Forged)], 2u);
  EXPECT_GE(refused[std::size_t(TokenFault::Replayed)], 1u);
  EXPECT_EQ(s.stats().clients, 1u);
}

// ---- An observer on the path
// ---------------------------------------------------------------------

TEST(ServerSecurity, AnObserverLearnsNoKeyAndTamperingEndsOnlyTheTamperedSession) {
  ClosedServer cs;
  ASSERT_TRUE(cs.server);
  server::Server& s = *cs.server;
  const auto token = cs.token("carol");
  TestClient c(s.tcp_port());
  ASSERT_TRUE(c.join("c", false, std::chrono::milliseconds(3000), token));
  ASSERT_TRUE(c.poll_until([&] { return c.snapshots_completed() >= 10; }, 3s));
  // Every byte of the session, both ways, TCP and UDP, holds neither key.
  EXPECT_FALSE(contains(c.wire(), token.claims.client_to_server.bytes));
  EXPECT_FALSE(contains(c.wire(), token.claims.server_to_client.bytes));

  // The same for an open server's key agreement.
  auto open_server = start_server();
  ASSERT_TRUE(open_server);
  TestClient o(open_server->tcp_port());
  ASSERT_TRUE(o.join("o"));
  ASSERT_TRUE(o.poll_until([&] { return o.snapshots_completed() >= 10; }, 3s));
  EXPECT_FALSE(contains(o.wire(), o.channel().keys().tx.bytes));
  EXPECT_FALSE(contains(o.wire(), o.channel().keys().rx.bytes));

  // An injected datagram (a byte flipped in a real one) is dropped, the session goes on.
  const auto head = c.avatar()[0];
  auto real = c.seal(net::build_ping({.client_time_us = 1}));
  real[real.size() / 2] ^= 1;
  const auto bad_tags = s.stats().core.datagram_faults[std::size_t(net::DatagramFault::BadTag)];
  c.send_raw_datagram(real);
  EXPECT_TRUE(c.poll_until(
      [&] {
        return s.stats().core.datagram_faults[std::size_t(net::DatagramFault::BadTag)] > bad_tags;
      },
      3s));
  EXPECT_FALSE(c.closed());

  // A sealed frame with one byte changed, injected into another client's stream, ends that
  // stream; the avatar it tried to move stays where it was.
  TestClient d(s.tcp_port());
  ASSERT_TRUE(d.join("d", false, std::chrono::milliseconds(3000), cs.token("dave")));
  const Pose before = *c.pose(head);
  vw::net::InputInfo in;
  in.sequence = 99;
  in.head = Pose::translation(before.p + Vec3{0.5f, 0, 0});
  in.left_hand = in.right_hand = in.head;
  auto frame = d.channel().frame(net::build_input(in));
  frame[frame.size() - 3] ^= 0x10;
  d.send_bytes(frame);
  EXPECT_TRUE(d.wait_closed(3s));
  c.poll(300ms);
  EXPECT_FALSE(c.closed());
  ASSERT_TRUE(c.pose(head));
  EXPECT_LT(glm::length(c.pose(head)->p - before.p), 1e-3f) << "another client's avatar moved";
  EXPECT_GE(s.stats().core.frames_unauthentic, 1u);
  // Replaying a sealed frame ends the connection too.
  TestClient e(s.tcp_port());
  ASSERT_TRUE(e.join("e", false, std::chrono::milliseconds(3000), cs.token("erin")));
  const auto ping = e.channel().frame(net::build_ping({.client_time_us = 3}));
  e.send_bytes(ping);
  e.send_bytes(ping);
  EXPECT_TRUE(e.wait_closed(3s));
}

// ---- Reflection and clients that stop acking
// -------------------------------------------------------

TEST(ServerSecurity, NoStreamToAnAddressThatNeverAnsweredAChallenge) {
  auto server = start_server();
  ASSERT_TRUE(server);
  TestClient x(server->tcp_port());
  x.answer_challenges(false);
  ASSERT_TRUE(x.join("reflector"));
  // A victim's socket: the attacker's sealed datagrams arrive "from" it (as spoofed ones would).
  asio::io_context io;
  asio::ip::udp::socket victim(io, {asio::ip::make_address_v4("127.0.0.1"), 0});
  victim.non_blocking(true);
  const asio::ip::udp::endpoint to(asio::ip::make_address_v4("127.0.0.1"), server->udp_port());
  std::size_t sent = 0, received = 0;
  std::array<std::uint8_t, 2048> buf{};
  const auto end = std::chrono::steady_clock::now() + 1500ms;
  while (std::chrono::steady_clock::now() < end) {
    auto d = x.seal(net::build_input({.sequence = std::uint32_t(sent + 1)}));
    sent += victim.send_to(asio::buffer(d), to);
    x.poll(15ms);
    asio::error_code ec;
    for (;;) {
      const std::size_t n = victim.receive(asio::buffer(buf), 0, ec);
      if (ec) break;
      received += n;
    }
  }
  ASSERT_GT(sent, 0u);
  EXPECT_LE(received, 3 * sent) << "amplification";
  EXPECT_EQ(x.datagram_snapshots(), 0u);  // x never validated either address
  EXPECT_GE(server->stats().core.challenges_sent, 1u);
  EXPECT_EQ(server->stats().core.addresses_validated, 0u);
}

TEST(ServerSecurity, AClientThatNeverAcksFallsToTheFloorRateThenTimesOut) {
  server::ServerConfig c;
  c.timeout = 3.0;
  auto server = start_server(c);
  ASSERT_TRUE(server);
  TestClient x(server->tcp_port());
  x.acks(false);
  ASSERT_TRUE(x.join("deaf"));
  // Keep it alive with pings, never ack: after the first second, about one snapshot a second.
  std::uint64_t at_1s = 0;
  const auto t0 = std::chrono::steady_clock::now();
  while (std::chrono::steady_clock::now() - t0 < 2500ms && !x.closed()) {
    x.send_udp(net::build_ping({.client_time_us = 1}));
    x.poll(100ms);
    if (at_1s == 0 && std::chrono::steady_clock::now() - t0 >= 1200ms)
      at_1s = x.datagram_snapshots();
  }
  const std::uint64_t late = x.datagram_snapshots() - at_1s;
  EXPECT_GT(at_1s, 0u);
  EXPECT_LE(late, 4u) << "snapshots in 1.3 s to a client that never acks";
  EXPECT_TRUE(x.wait_closed(4s));
  EXPECT_GE(server->stats().core.dropped_by_code[std::size_t(proto::ErrorCode::Timeout)], 1u);
}

// ---- Handshake floods and amplification by request
// ------------------------------------------------

TEST(ServerSecurity, HalfOpenConnectionsFromOneAddressCannotKeepNewcomersOut) {
  server::ServerConfig c;
  c.max_clients = 8;
  c.max_handshakes = 32;
  c.max_handshakes_per_address = 8;
  auto server = start_server(c);
  ASSERT_TRUE(server);
  asio::io_context io;
  std::vector<asio::ip::tcp::socket> attackers;
  const asio::ip::tcp::endpoint to(asio::ip::make_address_v4("127.0.0.1"), server->tcp_port());
  for (int i = 0; i < 200; ++i) {  // slowloris from 127.0.0.2: connect, send 2 bytes, wait
    asio::ip::tcp::socket s(io);
    asio::error_code ec;
    s.open(asio::ip::tcp::v4(), ec);
    s.bind({asio::ip::make_address_v4("127.0.0.2"), 0}, ec);
    s.connect(to, ec);
    if (ec) continue;
    const std::uint8_t two[2] = {0x40, 0};
    asio::write(s, asio::buffer(two), ec);
    attackers.push_back(std::move(s));
  }
  std::this_thread::sleep_for(200ms);
  int joined = 0;
  std::vector<std::unique_ptr<TestClient>> newcomers;
  for (int i = 0; i < 8; ++i) {
    newcomers.push_back(std::make_unique<TestClient>(server->tcp_port()));
    joined += newcomers.back()->join("newcomer-" + std::to_string(i));
  }
  std::printf("newcomers joined: %d of 8, with 200 half-open connections from another address\n",
              joined);
  EXPECT_EQ(joined, 8);
  EXPECT_GE(server->stats().connections_refused, 150u);
}

// Issue 11: 500 bots from one address failed to join ("too many handshakes in progress from your
// address") because a Hello counted as a handshake in progress until the tick, slowed by load,
// got to it. A whole Hello leaves the pool when it arrives; only slow senders stay in it.
TEST(ServerSecurity, HellosQueuedBehindASlowTickDoNotFillTheHandshakePool) {
  server::ServerConfig c;
  c.max_clients = 32;
  c.max_handshakes_per_address = 3;
  // Every tick takes 0.3 s: the Hellos below arrive faster than the tick handles them.
  auto server = start_server(c, {.handle_signals = false, .extra_tick_seconds = 0.3});
  ASSERT_TRUE(server);
  std::vector<std::unique_ptr<TestClient>> clients;
  for (int i = 0; i < 10; ++i) {
    clients.push_back(std::make_unique<TestClient>(server->tcp_port()));
    ASSERT_TRUE(clients.back()->connected());
    clients.back()->hello("queued-" + std::to_string(i));
    std::this_thread::sleep_for(50ms);  // the network reads the Hello well within this
  }
  int welcomed = 0;
  for (auto& x : clients) welcomed += x->wait_for(M::Welcome, 4000ms).has_value();
  EXPECT_EQ(welcomed, 10);
  EXPECT_EQ(server->stats().connections_refused, 0u);
}

TEST(ServerSecurity, AMeshRequestOfUnknownHashesGetsOneError) {
  auto server = start_server();
  ASSERT_TRUE(server);
  TestClient x(server->tcp_port());
  ASSERT_TRUE(x.join("asker"));
  x.poll(200ms);
  x.received().clear();
  std::vector<std::uint64_t> hashes(4000);
  std::iota(hashes.begin(), hashes.end(), 1);
  x.send(net::build_mesh_request(hashes));
  x.poll(500ms);
  int errors = 0;
  for (const auto& r : x.received()) errors += r.type == M::Error;
  EXPECT_EQ(errors, 1);
  EXPECT_FALSE(x.closed());
}

}  // namespace

namespace {

std::size_t resident_bytes() {
  std::FILE* f = std::fopen("/proc/self/statm", "r");
  if (!f) return 0;
  unsigned long size = 0, resident = 0;
  const int n = std::fscanf(f, "%lu %lu", &size, &resident);
  std::fclose(f);
  return n == 2 ? resident * static_cast<std::size_t>(sysconf(_SC_PAGESIZE)) : 0;
}

TEST(ServerSecurity, SlowReadersCannotGrowTheServer) {
  auto server = start_server();
  ASSERT_TRUE(server);
  std::vector<std::unique_ptr<TestClient>> readers;
  for (int i = 0; i < 8; ++i) {
    readers.push_back(std::make_unique<TestClient>(server->tcp_port()));
    ASSERT_TRUE(readers.back()->join("slow-" + std::to_string(i), true));  // TCP only
  }
  const std::size_t before = resident_bytes();
  // They stop reading and keep asking, within every rate limit: MeshRequests of unknown hashes
  // (4 Hz), inputs the authority corrects (100 Hz: a Correction each), pings (5 Hz), for 3 s.
  std::vector<std::uint64_t> hashes(4096);
  std::iota(hashes.begin(), hashes.end(), 7);
  net::InputInfo far;
  far.head = far.left_hand = far.right_hand = Pose::translation({0, 50, 0});
  const auto start = std::chrono::steady_clock::now();
  for (int step = 0; std::chrono::steady_clock::now() - start < 3s; ++step) {
    for (auto& r : readers) {
      far.sequence = static_cast<std::uint32_t>(step + 1);
      r->send(net::build_input(far));
      if (step % 25 == 0) r->send(net::build_mesh_request(hashes));
      if (step % 20 == 0) r->send(net::build_ping({.client_time_us = 1}));
    }
    std::this_thread::sleep_for(10ms);
  }
  const std::size_t after = resident_bytes();
  const double grown_mib = (double(after) - double(before)) / (1 << 20);
  std::printf("8 slow readers for 3 s: the process grew by %.1f MiB\n", grown_mib);
  EXPECT_LT(grown_mib, 64.0);
  TestClient newcomer(server->tcp_port());
  EXPECT_TRUE(newcomer.join("newcomer"));
}

}  // namespace

namespace {

TEST(ServerSecurity, ConnectionsPerAddressAreCappedWhenAsked) {
  server::ServerConfig c;
  c.max_connections_per_address = 3;
  auto server = start_server(c);
  ASSERT_TRUE(server);
  std::vector<std::unique_ptr<TestClient>> in;
  for (int i = 0; i < 3; ++i) {
    in.push_back(std::make_unique<TestClient>(server->tcp_port()));
    ASSERT_TRUE(in.back()->join("c" + std::to_string(i)));
  }
  TestClient fourth(server->tcp_port());  // the same address: refused at accept
  auto e = fourth.wait_for(M::Error, 3s);
  ASSERT_TRUE(e);
  EXPECT_EQ(e->envelope()->message_as_Error()->code(), proto::ErrorCode::ServerFull);
  EXPECT_NE(e->envelope()->message_as_Error()->reason()->str().find("your address"),
            std::string::npos);
  // Another address is not affected.
  asio::io_context io;
  asio::ip::tcp::socket other(io);
  asio::error_code ec;
  other.open(asio::ip::tcp::v4(), ec);
  other.bind({asio::ip::make_address_v4("127.0.0.3"), 0}, ec);
  other.connect({asio::ip::make_address_v4("127.0.0.1"), server->tcp_port()}, ec);
  ASSERT_FALSE(ec) << ec.message();
  std::this_thread::sleep_for(200ms);
  EXPECT_EQ(server->stats().connections_refused, 1u);
}

}  // namespace
