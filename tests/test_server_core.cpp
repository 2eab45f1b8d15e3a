// The server's sessions without sockets: ServerCore fed NetEvents, writing to a recording
// Transport. Handshake, catalogue and meshes, errors and drops, datagram checks, corrections,
// timeouts, shutdown.
#include <map>
#include <random>
#include <sstream>
#include <vector>

#include <gtest/gtest.h>
#include <spdlog/sinks/ostream_sink.h>
#include <spdlog/spdlog.h>

#include "test_channel.hpp"
#include "test_server_world.hpp"

#include "vw/geometry/primitives.hpp"
#include "vw/net/datagram.hpp"
#include "vw/net/frames.hpp"
#include "vw/net/snapshot.hpp"
#include "vw/server/core.hpp"
#include "vw/server/metrics.hpp"
#include "vw/server/server.hpp"

namespace {

using namespace vw;
using namespace vw::server;
using M = proto::Message;

struct Sent {
  ConnId conn = 0;
  M type = M::NONE;
  std::vector<std::uint8_t> bytes;
  bool snapshot_slot = false;
  const proto::Envelope* env() const { return flatbuffers::GetRoot<proto::Envelope>(bytes.data()); }
};

class RecordingTransport : public Transport {
 public:
  void send_frame(ConnId conn, SharedBytes framed) override { unframe(conn, *framed, false); }
  void send_snapshot(ConnId conn, SharedBytes framed) override { unframe(conn, *framed, true); }
  void send_datagram(const UdpEndpoint& to, std::vector<std::uint8_t> d) override {
    datagrams.push_back({to, std::move(d)});
  }
  void close(ConnId conn) override { closed.push_back(conn); }

  std::vector<Sent> of(ConnId conn, M type) const {
    std::vector<Sent> out;
    for (const Sent& s : frames) {
      if (s.conn == conn && s.type == type) out.push_back(s);
    }
    return out;
  }
  bool was_closed(ConnId conn) const {
    return std::find(closed.begin(), closed.end(), conn) != closed.end();
  }

  std::vector<Sent> frames;
  std::vector<std::pair<UdpEndpoint, std::vector<std::uint8_t>>> datagrams;
  std::vector<ConnId> closed;
  std::map<ConnId, vwtest::ClientChannel> channels;  // the client's side of each connection

 private:
  void unframe(ConnId conn, const std::vector<std::uint8_t>& framed, bool slot) {
    net::FrameReader reader(net::kMaxMeshesFrameBytes);
    ASSERT_TRUE(reader.feed(framed));
    while (auto p = reader.pop()) {
      auto bytes = channels[conn].receive(*p);
      ASSERT_TRUE(bytes) << "a sealed frame did not open";
      auto env = net::open_message(*bytes);
      ASSERT_TRUE(env) << env.error().message;
      frames.push_back({conn, (*env)->message_type(), std::move(*bytes), slot});
    }
    EXPECT_EQ(reader.buffered(), 0u);
  }
};

struct Fixture {
  World world;
  RecordingTransport transport;
  std::unique_ptr<ServerCore> core;
  double now = 0;

  explicit Fixture(ServerConfig config = {}, std::uint16_t udp_port = 9999) {
    scenes::SceneInfo scene = vwtest::build_wall_and_ball(world, 2, "test");
    CoreOptions opt;
    opt.config = config;
    opt.udp_port = udp_port;
    auto c = ServerCore::create(world, scene, opt, transport);
    EXPECT_TRUE(c) << (c ? "" : c.error().message);
    core = std::move(*c);
  }

  void connect(ConnId conn) {
    NetEvent e;
    e.kind = NetEvent::Kind::Connected;
    e.conn = conn;
    core->handle(std::move(e), now);
  }
  // One envelope from the client on conn (sealed once the server's Accept came).
  void frame(ConnId conn, std::vector<std::uint8_t> bytes) {
    NetEvent e;
    e.kind = NetEvent::Kind::Frame;
    e.conn = conn;
    e.bytes = transport.channels[conn].payload(bytes);
    core->handle(std::move(e), now);
  }
  const net::SessionKeys& keys(ConnId conn) { return transport.channels[conn].keys(); }
  void datagram(const UdpEndpoint& from, std::vector<std::uint8_t> bytes) {
    NetEvent e;
    e.kind = NetEvent::Kind::Datagram;
    e.from = from;
    e.bytes = std::move(bytes);
    core->handle(std::move(e), now);
  }
  void tick() {
    now += 1.0 / 60;
    core->tick(now);
  }
  // Connected + Hello; returns the Welcome.
  const proto::Welcome* join(ConnId conn, const std::string& name = "tester") {
    connect(conn);
    net::HelloInfo h;
    h.client_name = name;
    frame(conn, transport.channels[conn].hello(h));
    auto w = transport.of(conn, M::Welcome);
    if (w.size() != 1) return nullptr;
    welcomes.push_back(w[0]);
    return welcomes.back().env()->message_as_Welcome();
  }
  std::vector<Sent> welcomes;

  proto::ErrorCode last_error(ConnId conn) const {
    auto errors = transport.of(conn, M::Error);
    return errors.empty() ? proto::ErrorCode::None
                          : errors.back().env()->message_as_Error()->code();
  }
};

TEST(ServerCore, HelloGivesWelcomeCatalogueAndMeshes) {
  Fixture f;
  const proto::Welcome* w = f.join(1);
  ASSERT_NE(w, nullptr);
  EXPECT_EQ(w->protocol_version(), net::kProtocolVersion);
  EXPECT_NE(w->client_id(), 0u);
  EXPECT_EQ(w->udp_port(), 9999);
  // Accept came first, in the clear; the Welcome after it was sealed (it opened with our keys).
  ASSERT_EQ(f.transport.of(1, M::Accept).size(), 1u);
  EXPECT_TRUE(f.transport.channels[1].sealed());
  EXPECT_EQ(w->tick_rate(), 60);
  EXPECT_TRUE(net::check_welcome(*w));
  EXPECT_EQ(f.core->client_count(), 1u);
  // The avatar is in the world: three kinematic models at the first spawn point.
  const auto head = f.world.info(ModelId::unpack(w->avatar_head()));
  ASSERT_TRUE(head);
  EXPECT_EQ(head->kind, ModelKind::Kinematic);
  EXPECT_FLOAT_EQ(head->pose.p.y, 1.7f);
  EXPECT_TRUE(f.world.valid(ModelId::unpack(w->avatar_right_hand())));

  f.tick();
  auto cat = f.transport.of(1, M::Catalogue);
  ASSERT_EQ(cat.size(), 1u);
  const auto* entries = cat[0].env()->message_as_Catalogue()->entries();
  ASSERT_NE(entries, nullptr);
  EXPECT_EQ(entries->size(), f.world.model_count());
  std::vector<std::uint64_t> hashes;
  bool saw_head = false;
  for (const auto* e : *entries) {
    if (e->model_id() == w->avatar_head()) saw_head = true;
    if (std::find(hashes.begin(), hashes.end(), e->mesh_hash()) == hashes.end()) {
      hashes.push_back(e->mesh_hash());
    }
    EXPECT_NE(e->mesh_hash(), 0u);
  }
  EXPECT_TRUE(saw_head);
  EXPECT_EQ(hashes.size(), 5u);  // floor, wall, ball, avatar head, avatar hand

  f.frame(1, net::build_mesh_request(hashes));
  f.tick();  // meshes go out with the tick, paced by the client's backlog
  auto meshes = f.transport.of(1, M::Meshes);
  ASSERT_EQ(meshes.size(), hashes.size());
  for (const Sent& s : meshes) {
    const auto* m = s.env()->message_as_Meshes()->meshes()->Get(0);
    EXPECT_NE(std::find(hashes.begin(), hashes.end(), m->hash()), hashes.end());
    EXPECT_GT(m->indices()->size(), 0u);
  }
  // Asking again sends nothing more (each mesh goes once per session).
  f.frame(1, net::build_mesh_request(hashes));
  f.tick();
  EXPECT_EQ(f.transport.of(1, M::Meshes).size(), hashes.size());
  // An unknown hash is answered with a non-fatal error.
  const std::uint64_t unknown = 12345;
  f.frame(1, net::build_mesh_request({&unknown, 1}));
  EXPECT_EQ(f.last_error(1), proto::ErrorCode::Rejected);
  EXPECT_FALSE(f.transport.was_closed(1));
}

TEST(ServerCore, SecondClientGetsTheFirstsAvatarAndTheFirstLearnsOfTheSecond) {
  Fixture f;
  const proto::Welcome* a = f.join(1, "a");
  f.tick();
  const proto::Welcome* b = f.join(2, "b");
  ASSERT_TRUE(a && b);
  f.tick();
  // b's full catalogue holds a's head; a gets a delta with b's three models.
  auto cat_b = f.transport.of(2, M::Catalogue);
  ASSERT_EQ(cat_b.size(), 1u);
  bool a_in_b = false;
  for (const auto* e : *cat_b[0].env()->message_as_Catalogue()->entries()) {
    a_in_b |= e->model_id() == a->avatar_head();
  }
  EXPECT_TRUE(a_in_b);
  auto cat_a = f.transport.of(1, M::Catalogue);
  ASSERT_EQ(cat_a.size(), 2u);
  EXPECT_EQ(cat_a[1].env()->message_as_Catalogue()->entries()->size(), 3u);
  // b leaves: a is told which models were removed.
  f.frame(2, net::build_bye("done"));
  EXPECT_TRUE(f.transport.was_closed(2));
  f.tick();
  cat_a = f.transport.of(1, M::Catalogue);
  ASSERT_EQ(cat_a.size(), 3u);
  const auto* removed = cat_a[2].env()->message_as_Catalogue()->removed();
  ASSERT_NE(removed, nullptr);
  EXPECT_EQ(removed->size(), 3u);
  EXPECT_FALSE(f.world.valid(ModelId::unpack(b->avatar_head())));
  EXPECT_EQ(f.core->client_count(), 1u);
}

TEST(ServerCore, WrongVersionMalformedAndMisplacedMessagesAreFatal) {
  Fixture f;
  f.connect(1);
  net::HelloInfo h;
  h.protocol_version = 7;
  f.frame(1, net::build_hello(h));
  EXPECT_EQ(f.last_error(1), proto::ErrorCode::BadVersion);
  EXPECT_TRUE(f.transport.was_closed(1));
  EXPECT_TRUE(f.transport.of(1, M::Error)[0].env()->message_as_Error()->fatal());

  f.connect(2);
  f.frame(2, net::build_ping({.client_time_us = 5}));
  EXPECT_EQ(f.last_error(2), proto::ErrorCode::Malformed);
  EXPECT_TRUE(f.transport.was_closed(2));

  f.connect(3);
  std::mt19937 rng(7);
  std::vector<std::uint8_t> junk(200);
  for (auto& b : junk) b = static_cast<std::uint8_t>(rng());
  f.frame(3, junk);
  EXPECT_EQ(f.last_error(3), proto::ErrorCode::Malformed);

  ASSERT_TRUE(f.join(4));
  f.frame(4, net::build_pong({.client_time_us = 1, .server_time_us = 2, .server_tick = 3}));
  EXPECT_EQ(f.last_error(4), proto::ErrorCode::Malformed);  // a server message
  EXPECT_TRUE(f.transport.was_closed(4));
  EXPECT_EQ(f.core->session_count(), 0u);
  EXPECT_EQ(f.core->client_count(), 0u);
  EXPECT_EQ(f.core->counters().dropped, 4u);
}

TEST(ServerCore, ServerFullRefusesTheExtraClient) {
  ServerConfig c;
  c.max_clients = 1;
  Fixture f(c);
  ASSERT_TRUE(f.join(1));
  EXPECT_EQ(f.join(2), nullptr);
  EXPECT_EQ(f.last_error(2), proto::ErrorCode::ServerFull);
  EXPECT_TRUE(f.transport.was_closed(2));
  EXPECT_FALSE(f.transport.was_closed(1));
}

TEST(ServerCore, DatagramsAreAuthenticatedBeforeTheyAreRead) {
  Fixture f;
  const proto::Welcome* w = f.join(1);
  ASSERT_NE(w, nullptr);
  const auto keys = f.keys(1);
  UdpEndpoint from;
  from.port = 4242;
  f.tick();
  EXPECT_TRUE(f.transport.datagrams.empty());  // no endpoint known yet

  // Garbage, a stranger's id, the right id with the wrong key, a truncated seal.
  f.datagram(from, {1, 2, 3});
  const auto stranger = net::seal(net::SessionKey::random(), net::Direction::ClientToServer,
                                  w->client_id() + 1, 0, net::build_ping({}));
  f.datagram(from, *stranger);
  const auto forged = net::seal(net::SessionKey::random(), net::Direction::ClientToServer,
                                w->client_id(), 0, net::build_ping({}));
  f.datagram(from, *forged);
  auto good = *net::seal(keys.tx, net::Direction::ClientToServer, w->client_id(), 0,
                         net::build_ping({.client_time_us = 77}));
  f.datagram(from, {good.begin(), good.end() - 5});
  const auto& c = f.core->counters();
  EXPECT_EQ(c.datagrams_unroutable, 1u);
  EXPECT_EQ(c.datagrams_unknown_client, 1u);
  EXPECT_GE(c.datagram_faults[std::size_t(net::DatagramFault::BadTag)], 2u);
  EXPECT_TRUE(f.transport.datagrams.empty());
  EXPECT_FALSE(f.transport.was_closed(1));

  // The real one from an address not yet validated gets a Challenge, no bigger than 3x it;
  // its replay is dropped.
  f.datagram(from, good);
  ASSERT_EQ(f.transport.datagrams.size(), 1u);
  EXPECT_EQ(f.transport.datagrams[0].first, from);
  EXPECT_LE(f.transport.datagrams[0].second.size(), 3 * good.size());
  auto challenge =
      net::open(keys.rx, net::Direction::ServerToClient, f.transport.datagrams[0].second);
  ASSERT_TRUE(challenge);
  auto env = net::open_message(challenge->payload);
  ASSERT_TRUE(env);
  ASSERT_EQ((*env)->message_type(), M::Challenge);
  f.datagram(from, good);
  EXPECT_EQ(c.datagram_faults[std::size_t(net::DatagramFault::Replayed)], 1u);
  EXPECT_EQ(f.transport.datagrams.size(), 1u);
  // The answer from that address validates it; then a Ping is answered there.
  f.datagram(from,
             *net::seal(keys.tx, net::Direction::ClientToServer, w->client_id(), 1,
                        net::build_challenge_response((*env)->message_as_Challenge()->cookie())));
  EXPECT_EQ(c.addresses_validated, 1u);
  f.datagram(from, *net::seal(keys.tx, net::Direction::ClientToServer, w->client_id(), 2,
                              net::build_ping({.client_time_us = 77})));
  ASSERT_EQ(f.transport.datagrams.size(), 2u);
  auto pong = net::open(keys.rx, net::Direction::ServerToClient, f.transport.datagrams[1].second);
  ASSERT_TRUE(pong);
  env = net::open_message(pong->payload);
  ASSERT_TRUE(env);
  ASSERT_EQ((*env)->message_type(), M::Pong);
  EXPECT_EQ((*env)->message_as_Pong()->client_time_us(), 77u);

  // Now the endpoint is known: snapshots flow, and decode.
  f.tick();
  ASSERT_GT(f.transport.datagrams.size(), 2u);
  net::SnapshotReceiver receiver({.codec = *net::codec_from_welcome(*w)});
  for (std::size_t i = 2; i < f.transport.datagrams.size(); ++i) {
    auto d = net::open(keys.rx, net::Direction::ServerToClient, f.transport.datagrams[i].second);
    ASSERT_TRUE(d);
    EXPECT_NE(receiver.apply_envelope(d->payload), net::PartStatus::Malformed);
  }
  ASSERT_TRUE(receiver.latest_complete_tick());
  const auto ball = f.world.find("ball");
  ASSERT_TRUE(receiver.pose(ball->slot()));
  EXPECT_NEAR(receiver.pose(ball->slot())->p.y, f.world.info(*ball)->pose.p.y, 1e-3f);
}

TEST(ServerCore, AMoveThroughAWallIsCorrected) {
  Fixture f;
  const proto::Welcome* w = f.join(1);
  ASSERT_NE(w, nullptr);
  for (int i = 0; i < 18; ++i) f.tick();  // 0.3 s: time enough for 1.5 m at 5 m/s
  const AvatarPoses spawn = spawn_poses(net::from_proto(*w->spawn()));
  auto input = [&](std::uint32_t seq, const Vec3& d) {
    net::InputInfo in;
    in.sequence = seq;
    in.head = spawn.head;
    in.left_hand = spawn.left;
    in.right_hand = spawn.right;
    in.head.p += d;
    in.left_hand.p += d;
    in.right_hand.p += d;
    return net::build_input(in);
  };
  f.frame(1, input(1, {1.5f, 0, 0}));
  f.tick();
  auto corrections = f.transport.of(1, M::Correction);
  ASSERT_EQ(corrections.size(), 1u);
  const auto* c = corrections[0].env()->message_as_Correction();
  EXPECT_EQ(c->input_sequence(), 1u);
  EXPECT_NE(c->reason()->str().find("passes through 'wall'"), std::string::npos)
      << c->reason()->str();
  EXPECT_NEAR(c->head()->p().x(), 0.0f, 1e-6f);
  EXPECT_NEAR(f.world.info(ModelId::unpack(w->avatar_head()))->pose.p.x, 0.0f, 1e-5f);

  // A move that stays on this side (after time enough for it) is obeyed.
  for (int i = 0; i < 18; ++i) f.tick();
  f.frame(1, input(2, {0.5f, 0.1f, 0}));
  f.tick();
  EXPECT_EQ(f.transport.of(1, M::Correction).size(), 1u);
  // The head gets there at its speed limit (10 m/s, 1/6 m a step: step_towards), in 4 steps.
  EXPECT_LT(f.world.info(ModelId::unpack(w->avatar_head()))->pose.p.x, 0.5f);
  for (int i = 0; i < 3; ++i) f.tick();
  EXPECT_NEAR(f.world.info(ModelId::unpack(w->avatar_head()))->pose.p.x, 0.5f, 1e-4f);
  // A stale (reordered) input is ignored.
  f.frame(1, input(1, {0, 0, 0}));
  f.tick();
  EXPECT_NEAR(f.world.info(ModelId::unpack(w->avatar_head()))->pose.p.x, 0.5f, 1e-4f);
  EXPECT_EQ(f.core->counters().inputs_stale, 1u);
  // A NaN pose is corrected too (not obeyed, not a crash).
  net::InputInfo bad;
  bad.sequence = 3;
  bad.head.p.x = std::numeric_limits<float>::quiet_NaN();
  f.frame(1, net::build_input(bad));
  f.tick();
  EXPECT_EQ(f.transport.of(1, M::Correction).size(), 2u);
  EXPECT_FALSE(f.transport.was_closed(1));
}

TEST(ServerCore, AFlightThroughTheCeilingIsCorrected) {
  Fixture f;  // the wall is 3 m high: the world's ceiling is 3 m less a head's radius
  const proto::Welcome* w = f.join(1);
  ASSERT_NE(w, nullptr);
  for (int i = 0; i < 30; ++i) f.tick();  // 0.5 s: time enough for 1.5 m
  const AvatarPoses spawn = spawn_poses(net::from_proto(*w->spawn()));
  net::InputInfo in;
  in.sequence = 1;
  in.head = spawn.head;
  in.left_hand = spawn.left;
  in.right_hand = spawn.right;
  in.head.p.y += 1.5f;  // to 3.2 m, over the wall
  f.frame(1, net::build_input(in));
  f.tick();
  auto corrections = f.transport.of(1, M::Correction);
  ASSERT_EQ(corrections.size(), 1u);
  const auto* c = corrections[0].env()->message_as_Correction();
  EXPECT_NE(c->reason()->str().find("head: above the ceiling"), std::string::npos)
      << c->reason()->str();
  EXPECT_NEAR(c->head()->p().y(), spawn.head.p.y, 1e-5f);
  EXPECT_NEAR(f.world.info(ModelId::unpack(w->avatar_head()))->pose.p.y, spawn.head.p.y, 1e-5f);
}

// Inputs that arrive after a gap: the jump is accepted (the gap's time is credited), but the
// kinematic hand covers it at the speed limit, over several steps, not in one: its velocity,
// with which it hits and throws bodies, never exceeds max_hand_speed (20 m/s).
TEST(ServerCore, AJumpAfterAGapIsDrivenAtTheSpeedLimit) {
  Fixture f;
  const proto::Welcome* w = f.join(1);
  ASSERT_NE(w, nullptr);
  for (int i = 0; i < 12; ++i) f.tick();  // 0.2 s without an input
  const AvatarPoses spawn = spawn_poses(net::from_proto(*w->spawn()));
  const ModelId right = ModelId::unpack(w->avatar_right_hand());
  net::InputInfo in;
  in.sequence = 1;
  in.head = spawn.head;
  in.left_hand = spawn.left;
  in.right_hand = spawn.right;
  in.right_hand.p.y += 0.8f;  // 0.8 m up in 0.2 s: 4 m/s, inside the limits
  f.frame(1, net::build_input(in));
  f.tick();
  EXPECT_TRUE(f.transport.of(1, M::Correction).empty());
  const float per_step = 20.0f / 60;
  EXPECT_NEAR(f.world.info(right)->pose.p.y, spawn.right.p.y + per_step, 1e-4f);
  EXPECT_LE(glm::length(f.world.info(right)->linear_velocity), 20.0f + 1e-3f);
  f.tick();
  EXPECT_NEAR(f.world.info(right)->pose.p.y, spawn.right.p.y + 2 * per_step, 1e-4f);
  f.tick();  // the rest, 0.133 m
  EXPECT_NEAR(f.world.info(right)->pose.p.y, spawn.right.p.y + 0.8f, 1e-5f);
  f.tick();  // there: still
  EXPECT_NEAR(f.world.info(right)->pose.p.y, spawn.right.p.y + 0.8f, 1e-5f);
  EXPECT_LT(glm::length(f.world.info(right)->linear_velocity), 1e-5f);
}

// A client handed over by a neighbouring region (expect_arrival) walks on while it loads the
// world, so its first input may be metres from the arrival poses: it is judged against the time
// since they were taken, not the 0.5 s any pause earns. Without that its head was refused for
// good and it never crossed a door (RegionThree). A plain join earns no such credit, nor does an
// arrival that jumps faster than the speed limit.
TEST(ServerCore, AnArrivalsFirstInputMayHaveWalkedOnSinceItsTicket) {
  Fixture f;
  const AvatarPoses at = spawn_poses(Pose::translation({-4.0f, 1.7f, -3.0f}));
  f.core->expect_arrival("vwh1-walked", at, 10.0, 7);
  auto arrive = [&](ConnId conn, const std::string& ticket) {
    f.connect(conn);
    net::HelloInfo h;
    h.client_name = "walker";
    h.auth_token = ticket;
    f.frame(conn, f.transport.channels[conn].hello(h));
    auto w = f.transport.of(conn, M::Welcome);
    ASSERT_EQ(w.size(), 1u);
    f.welcomes.push_back(w[0]);
  };
  auto moved_by = [&](std::uint32_t seq, const AvatarPoses& from, const Vec3& d) {
    net::InputInfo in;
    in.sequence = seq;
    in.head = from.head;
    in.left_hand = from.left;
    in.right_hand = from.right;
    for (Pose* p : {&in.head, &in.left_hand, &in.right_hand}) p->p += d;
    return net::build_input(in);
  };
  arrive(1, "vwh1-walked");
  ASSERT_NE(f.join(2), nullptr);
  const auto* plain = f.welcomes.back().env()->message_as_Welcome();
  const AvatarPoses spawn = spawn_poses(net::from_proto(*plain->spawn()));
  const auto* walked = f.welcomes.front().env()->message_as_Welcome();
  EXPECT_NEAR(net::from_proto(*walked->spawn()).p.x, -4.0f, 1e-5f);  // the arrival poses
  for (int i = 0; i < 180; ++i) f.tick();          // 3 s of loading, walking 2 m/s meanwhile
  f.frame(1, moved_by(1, at, {0, 0, 6}));          // 6 m: within 3 s at 10 m/s, over 0.5 s worth
  f.frame(2, moved_by(1, spawn, {-4, 0, -3.5f}));  // a plain client's 5.3 m: over 0.5 s worth
  f.tick();
  EXPECT_TRUE(f.transport.of(1, M::Correction).empty());
  ASSERT_EQ(f.transport.of(2, M::Correction).size(), 1u);
  EXPECT_NE(
      f.transport.of(2, M::Correction)[0].env()->message_as_Correction()->reason()->str().find(
          "moves faster"),
      std::string::npos);
  // Then the arrival is judged as any client: 6 m back at once is refused.
  f.frame(1, moved_by(2, at, {0, 0, 0}));
  f.tick();
  EXPECT_EQ(f.transport.of(1, M::Correction).size(), 1u);

  // An arrival 0.2 s after its ticket may not be 6 m away.
  f.core->expect_arrival("vwh1-jumped", at, f.now + 10.0, 8);
  arrive(3, "vwh1-jumped");
  for (int i = 0; i < 12; ++i) f.tick();
  f.frame(3, moved_by(1, at, {0, 0, 6}));
  f.tick();
  EXPECT_EQ(f.transport.of(3, M::Correction).size(), 1u);
}

TEST(ServerCore, AnInputFloodGetsOneRateLimitedErrorASecond) {
  Fixture f;
  const proto::Welcome* w = f.join(1);
  ASSERT_NE(w, nullptr);
  const AvatarPoses spawn = spawn_poses(net::from_proto(*w->spawn()));
  // 3 s of 1000 Inputs a second (the limit is 120), a tick every 16 ms.
  std::size_t bytes_in = 0;
  const double t0 = f.now;
  for (std::uint32_t ms = 1; ms <= 3000; ++ms) {
    f.now = t0 + ms / 1000.0;
    net::InputInfo in;
    in.sequence = ms;
    in.head = spawn.head;
    in.left_hand = spawn.left;
    in.right_hand = spawn.right;
    auto bytes = net::build_input(in);
    bytes_in += bytes.size();
    f.frame(1, std::move(bytes));
    if (ms % 16 == 0) f.core->tick(f.now);
  }
  std::size_t errors = 0, bytes_out = 0;
  for (const Sent& e : f.transport.of(1, M::Error)) {
    const auto* err = e.env()->message_as_Error();
    EXPECT_EQ(err->code(), proto::ErrorCode::RateLimited);
    EXPECT_FALSE(err->fatal());
    ++errors;
    bytes_out += e.bytes.size();
  }
  EXPECT_EQ(errors, 3u);  // once in each second of the flood
  EXPECT_EQ(f.core->counters().input_flood_errors, 3u);
  EXPECT_GT(f.core->counters().inputs_rate_limited, 2000u);
  EXPECT_LT(bytes_out, bytes_in / 100);
  EXPECT_FALSE(f.transport.was_closed(1));
  ServerStats stats;
  stats.core = f.core->counters();
  EXPECT_NE(render_metrics(stats).find("\nvw_input_flood_errors_total 3\n"), std::string::npos);
}

TEST(ServerCore, PeerNamesAndReasonsAreEscapedInTheLog) {
  std::ostringstream log;
  auto sink = std::make_shared<spdlog::sinks::ostream_sink_mt>(log);
  auto saved = spdlog::default_logger();
  spdlog::set_default_logger(std::make_shared<spdlog::logger>("capture", sink));
  spdlog::set_level(spdlog::level::info);
  {
    Fixture f;
    ASSERT_NE(f.join(1, "eve\n[info] client 1 'admin' joined \"x\""), nullptr);
    f.frame(1, net::build_bye("gone\r\n[warn] forged"));
  }
  spdlog::set_default_logger(saved);
  const std::string text = log.str();
  EXPECT_NE(text.find("'eve\\n[info] client 1 'admin' joined \\\"x\\\"' joined"), std::string::npos)
      << text;
  EXPECT_NE(text.find("left: Bye: gone\\r\\n[warn] forged"), std::string::npos) << text;
  std::istringstream lines(text);
  for (std::string line; std::getline(lines, line);) {
    EXPECT_FALSE(line.starts_with("[info] client 1 'admin'")) << "a forged line: " << line;
    EXPECT_FALSE(line.starts_with("[warn] forged")) << "a forged line: " << line;
  }
}

TEST(ServerCore, CommandsAreJudgedAndFloodsDropped) {
  Fixture f;
  const proto::Welcome* w = f.join(1);
  ASSERT_NE(w, nullptr);
  f.tick();
  net::CommandInfo grab;
  grab.sequence = 1;
  grab.kind = proto::CommandKind::Grab;
  grab.target = f.world.find("ball")->pack();  // 2 m away: out of reach
  f.frame(1, net::build_command(grab));
  f.tick();
  // A refusal is a CommandResult naming the command, never an Error.
  EXPECT_EQ(f.last_error(1), proto::ErrorCode::None);
  const auto results = f.transport.of(1, M::CommandResult);  // copies: keep them alive
  ASSERT_EQ(results.size(), 1u);
  const auto* r = results[0].env()->message_as_CommandResult();
  EXPECT_EQ(r->sequence(), 1u);
  EXPECT_EQ(r->kind(), proto::CommandKind::Grab);
  EXPECT_EQ(r->code(), proto::CommandCode::OutOfReach);
  EXPECT_EQ(r->target(), grab.target);
  EXPECT_NE(r->reason()->str().find("out of reach"), std::string::npos);
  EXPECT_FALSE(f.transport.was_closed(1));
  // Hundreds of commands at once: over the 30/s budget, the client is dropped.
  for (std::uint32_t i = 0; i < 200 && !f.transport.was_closed(1); ++i) {
    grab.sequence = 2 + i;
    f.frame(1, net::build_command(grab));
  }
  EXPECT_TRUE(f.transport.was_closed(1));
  EXPECT_EQ(f.last_error(1), proto::ErrorCode::RateLimited);
  EXPECT_FALSE(f.world.valid(ModelId::unpack(w->avatar_head())));
}

// Each refusal the core can see on the wire, with its code and the command's sequence (the
// judgements behind them: ServerAuthority's tests).
TEST(ServerCore, RefusedCommandsGetTheirCodeAndSequence) {
  Fixture f;
  ASSERT_NE(f.join(1), nullptr);
  f.tick();
  struct Case {
    proto::CommandKind kind;
    std::uint64_t target;
    proto::CommandCode code;
  };
  const std::uint64_t unknown = ModelId{9999, 7}.pack();
  const std::vector<Case> cases{
      {proto::CommandKind::Grab, f.world.find("ball")->pack(), proto::CommandCode::OutOfReach},
      {proto::CommandKind::Grab, f.world.find("wall")->pack(), proto::CommandCode::NotDynamic},
      {proto::CommandKind::Grab, unknown, proto::CommandCode::UnknownModel},
      {proto::CommandKind::Push, f.world.find("ball")->pack(), proto::CommandCode::OutOfReach},
      {proto::CommandKind::Push, unknown, proto::CommandCode::UnknownModel},
      {proto::CommandKind::Release, 0, proto::CommandCode::HandEmpty},
  };
  std::uint32_t seq = 40;  // any start: the result echoes what the client sent
  for (const Case& c : cases) {
    net::CommandInfo cmd;
    cmd.sequence = ++seq;
    cmd.kind = c.kind;
    cmd.hand = proto::Hand::Left;
    cmd.target = c.target;
    cmd.impulse = {0, 0, -1};
    f.frame(1, net::build_command(cmd));
    f.tick();
    const auto results = f.transport.of(1, M::CommandResult);
    ASSERT_FALSE(results.empty());
    const auto* r = results.back().env()->message_as_CommandResult();
    EXPECT_EQ(r->sequence(), seq) << proto::EnumNameCommandCode(c.code);
    EXPECT_EQ(r->kind(), c.kind) << proto::EnumNameCommandCode(c.code);
    EXPECT_EQ(r->code(), c.code) << "expected " << proto::EnumNameCommandCode(c.code) << ", got "
                                 << proto::EnumNameCommandCode(r->code()) << ": "
                                 << r->reason()->str();
    EXPECT_EQ(r->target(), c.target);
  }
  EXPECT_EQ(f.transport.of(1, M::CommandResult).size(), cases.size());
  // More than max_commands_per_tick (8) in one tick: the ninth and tenth are RateLimited,
  // before they are judged, each with its own sequence.
  for (std::uint32_t i = 0; i < 10; ++i) {
    net::CommandInfo cmd;
    cmd.sequence = 100 + i;
    cmd.kind = proto::CommandKind::Release;
    f.frame(1, net::build_command(cmd));
  }
  std::vector<std::uint32_t> limited;
  for (const Sent& s : f.transport.of(1, M::CommandResult)) {
    const auto* r = s.env()->message_as_CommandResult();
    if (r->code() == proto::CommandCode::RateLimited) limited.push_back(r->sequence());
  }
  EXPECT_EQ(limited, (std::vector<std::uint32_t>{108, 109}));
  EXPECT_FALSE(f.transport.was_closed(1));
  EXPECT_EQ(f.last_error(1), proto::ErrorCode::None);
}

// One client in the Fixture's world walked up to the ball: its head 1.2 m up beside it, its
// right hand 0.35 m over the ball's centre (0.15 m over its top), Inputs with a steady
// client clock, and commands on the ball.
struct AtTheBall {
  Fixture f;
  const proto::Welcome* w = nullptr;
  ModelId ball, right;
  AvatarPoses at;
  std::uint32_t seq = 0;
  std::uint64_t client_us = 1'000'000;

  // Lets the ball (0, 2, -2) fall to the floor and walks there in 90 steps (about 1.7 m/s).
  void walk() {
    w = f.join(1);
    ASSERT_NE(w, nullptr);
    ball = *f.world.find("ball");
    right = ModelId::unpack(w->avatar_right_hand());
    for (int i = 0; i < 120; ++i) f.tick();
    const Vec3 rest = f.world.info(ball)->pose.p;
    ASSERT_NEAR(rest.y, 0.2f, 0.02f);
    const AvatarPoses spawn = spawn_poses(net::from_proto(*w->spawn()));
    AvatarPoses goal = spawn;
    goal.head.p = {0, 1.2f, -1.2f};
    goal.left.p = goal.head.p + (spawn.left.p - spawn.head.p);
    goal.right.p = rest + Vec3{0, 0.35f, 0};
    at = spawn;
    for (int i = 1; i <= 110; ++i) {
      const float t = std::min(1.0f, static_cast<float>(i) / 90.0f);
      for (Part part : {Part::Head, Part::LeftHand, Part::RightHand}) {
        at[part].p = spawn[part].p + (goal[part].p - spawn[part].p) * t;
      }
      input();
      f.tick();
    }
    ASSERT_TRUE(f.transport.of(1, M::Correction).empty());
  }
  void input() {
    net::InputInfo in;
    in.sequence = ++seq;
    in.client_time_us = client_us += 16'667;
    in.head = at.head;
    in.left_hand = at.left;
    in.right_hand = at.right;
    f.frame(1, net::build_input(in));
  }
  void command(proto::CommandKind kind) {
    net::CommandInfo c;
    c.sequence = ++seq;
    c.kind = kind;
    c.target = ball.pack();
    f.frame(1, net::build_command(c));
  }
  void grab() {
    command(proto::CommandKind::Grab);
    f.tick();
    ASSERT_EQ(f.world.held_by(right), ball);
    for (int i = 0; i < 10; ++i) {
      input();
      f.tick();
    }
  }
  void expect_no_correction() {
    for (const Sent& c : f.transport.of(1, M::Correction)) {
      ADD_FAILURE() << "corrected: " << c.env()->message_as_Correction()->reason()->str();
    }
  }
};

// A Release without a velocity throws with the hand's motion before it, taken when the command
// arrives: Inputs that come after it, before the tick judges it (a page's hand going back to
// rest at 8 m/s once the button is up), moved the estimate and threw a dropped ball 7 m.
TEST(ServerCore, AReleaseThrowsWithTheHandsMotionBeforeItNotAfter) {
  AtTheBall a;
  ASSERT_NO_FATAL_FAILURE(a.walk());
  ASSERT_NO_FATAL_FAILURE(a.grab());
  // Let go, then two Inputs at 8 m/s sideways before the tick (16 m/s for that step, inside the
  // hand's limit): the ball drops, not thrown.
  a.command(proto::CommandKind::Release);
  for (int i = 0; i < 2; ++i) {
    a.at.right.p.x += 8.0f / 60;
    a.input();
  }
  a.f.tick();
  EXPECT_FALSE(a.f.world.held_by(a.right));
  const Vec3 dropped = a.f.world.info(a.ball)->linear_velocity;
  EXPECT_LT(std::hypot(dropped.x, dropped.z), 0.05f) << dropped.x << ", " << dropped.z;
  EXPECT_TRUE(a.f.transport.of(1, M::CommandResult).empty());

  // A hand carried at 2 m/s when it lets go throws at about 2 m/s, whatever comes after.
  for (int i = 0; i < 120; ++i) {
    a.at.right.p = a.f.world.info(a.ball)->pose.p + Vec3{0, 0.35f, 0};
    a.input();
    a.f.tick();
  }
  ASSERT_NO_FATAL_FAILURE(a.grab());
  for (int i = 0; i < 8; ++i) {
    a.at.right.p.x += 2.0f / 60;
    a.input();
    a.f.tick();
  }
  a.command(proto::CommandKind::Release);
  for (int i = 0; i < 2; ++i) {
    a.at.right.p.x -= 8.0f / 60;
    a.input();
  }
  a.f.tick();
  const Vec3 thrown = a.f.world.info(a.ball)->linear_velocity;
  EXPECT_NEAR(thrown.x, 2.0f, 0.1f);
  EXPECT_NEAR(thrown.z, 0.0f, 0.1f);
  a.expect_no_correction();
}

// A grab within reach of where the server accepted the hand is obeyed though the kinematic hand,
// driven at 20 m/s, is still on its way there: on a loaded server the hand lags its Inputs by
// several ticks, and the page's grabs, sent once its own hand was there, came back OutOfReach.
TEST(ServerCore, AGrabIsInReachOfTheAcceptedHandWhileTheHandCatchesUp) {
  AtTheBall a;
  ASSERT_NO_FATAL_FAILURE(a.walk());
  const Vec3 over = a.at.right.p;
  // The hand up 0.6 m (out of reach), settled there; then back over the ball in one Input after
  // a 0.25 s gap (2.4 m/s), and the Grab in the same tick.
  for (int i = 0; i < 20; ++i) {
    a.at.right.p.y += i < 10 ? 0.06f : 0.0f;
    a.input();
    a.f.tick();
  }
  for (int i = 0; i < 15; ++i) a.f.tick();
  a.at.right.p = over;
  a.input();
  a.command(proto::CommandKind::Grab);
  a.f.tick();
  EXPECT_GT(a.f.world.info(a.right)->pose.p.y, over.y + 0.2f) << "the hand was already there";
  for (const Sent& r : a.f.transport.of(1, M::CommandResult)) {
    ADD_FAILURE() << "refused: " << r.env()->message_as_CommandResult()->reason()->str();
  }
  EXPECT_EQ(a.f.world.held_by(a.right), a.ball);
  // Out of reach of both is still refused.
  a.command(proto::CommandKind::Release);
  a.f.tick();
  for (int i = 0; i < 20; ++i) {
    a.at.right.p.y += i < 10 ? 0.06f : 0.0f;
    a.input();
    a.f.tick();
  }
  a.command(proto::CommandKind::Grab);
  a.f.tick();
  const auto results = a.f.transport.of(1, M::CommandResult);
  ASSERT_EQ(results.size(), 1u);
  EXPECT_EQ(results[0].env()->message_as_CommandResult()->code(), proto::CommandCode::OutOfReach);
  a.expect_no_correction();
}

// Inputs are judged in the core clock's time: a late tick that dropped steps (the catch-up
// limit) stood for more than its one step, and a head that walked on at 5 m/s meanwhile is not
// "too fast".
TEST(ServerCore, AnInputAfterALateTickIsJudgedInWallTime) {
  Fixture f;
  const proto::Welcome* w = f.join(1);
  ASSERT_NE(w, nullptr);
  AvatarPoses at = spawn_poses(net::from_proto(*w->spawn()));
  std::uint32_t seq = 0;
  auto input = [&] {
    net::InputInfo in;
    in.sequence = ++seq;
    in.head = at.head;
    in.left_hand = at.left;
    in.right_hand = at.right;
    f.frame(1, net::build_input(in));
  };
  for (int i = 0; i < 10; ++i) {
    input();
    f.tick();
  }
  // Each tick 0.1 s late (one step for six), the head 0.5 m further each time: 5 m/s of wall time.
  for (int i = 0; i < 3; ++i) {
    for (Part part : {Part::Head, Part::LeftHand, Part::RightHand}) at[part].p.x -= 0.5f;
    input();
    f.now += 0.1 - 1.0 / 60;
    f.tick();
  }
  for (const Sent& c : f.transport.of(1, M::Correction)) {
    ADD_FAILURE() << "corrected: " << c.env()->message_as_Correction()->reason()->str();
  }
  // Twice as far in the same time (10 m/s plus the slack is the limit) is corrected.
  for (Part part : {Part::Head, Part::LeftHand, Part::RightHand}) at[part].p.x -= 1.2f;
  input();
  f.now += 0.1 - 1.0 / 60;
  f.tick();
  EXPECT_EQ(f.transport.of(1, M::Correction).size(), 1u);
}

TEST(ServerCore, SilentClientsTimeOut) {
  ServerConfig c;
  c.timeout = 1.0;
  c.hello_timeout = 0.5;
  Fixture f(c);
  f.connect(1);                           // never says Hello
  ASSERT_TRUE(f.join(2));                 // says Hello, then nothing
  for (int i = 0; i < 40; ++i) f.tick();  // 0.67 s
  EXPECT_EQ(f.last_error(1), proto::ErrorCode::Timeout);
  EXPECT_FALSE(f.transport.was_closed(2));
  for (int i = 0; i < 40; ++i) f.tick();  // 1.33 s
  EXPECT_EQ(f.last_error(2), proto::ErrorCode::Timeout);
  EXPECT_TRUE(f.transport.was_closed(2));
}

TEST(ServerCore, ShutdownSaysByeToEveryone) {
  Fixture f;
  ASSERT_TRUE(f.join(1));
  ASSERT_TRUE(f.join(2));
  f.connect(3);
  f.core->shutdown("maintenance");
  for (ConnId c : {1u, 2u, 3u}) {
    auto byes = f.transport.of(c, M::Bye);
    ASSERT_EQ(byes.size(), 1u) << c;
    EXPECT_EQ(byes[0].env()->message_as_Bye()->reason()->str(), "maintenance");
    EXPECT_TRUE(f.transport.was_closed(c));
  }
  EXPECT_EQ(f.core->session_count(), 0u);
}

TEST(ServerCore, TcpOnlyClientsGetSnapshotsInTheirSlot) {
  ServerConfig c;
  c.tcp_only = true;
  Fixture f(c, 0);
  const proto::Welcome* w = f.join(1);
  ASSERT_NE(w, nullptr);
  EXPECT_EQ(w->udp_port(), 0);
  f.tick();
  f.tick();
  std::size_t slot = 0;
  for (const Sent& s : f.transport.frames) slot += s.snapshot_slot && s.type == M::Snapshot;
  EXPECT_GE(slot, 2u);
  EXPECT_TRUE(f.transport.datagrams.empty());
}

TEST(ServerCore, MeshHashIsContentOnly) {
  const Mesh a = *primitives::box({1, 2, 3});
  const Mesh b = *primitives::box({1, 2, 3});
  const Mesh c = *primitives::box({1, 2, 3.001f});
  EXPECT_EQ(mesh_hash(a), mesh_hash(b));
  EXPECT_NE(mesh_hash(a), mesh_hash(c));
}

}  // namespace

namespace {

TEST(ServerCore, LateTicksCatchUpWithoutSpiralling) {
  using vw::server::plan_tick;
  const double period = 1.0 / 60;
  auto on_time = plan_tick(0.0, period, 4);
  EXPECT_EQ(on_time.due, 1u);
  EXPECT_EQ(on_time.run, 1u);
  EXPECT_FALSE(on_time.late());
  auto slightly = plan_tick(0.5 * period, period, 4);  // jitter within the period: not late
  EXPECT_FALSE(slightly.late());
  auto two = plan_tick(1.5 * period, period, 4);
  EXPECT_TRUE(two.late());
  EXPECT_EQ(two.run, 2u);
  EXPECT_EQ(two.dropped, 0u);
  auto stalled = plan_tick(10.0, period, 4);  // ten seconds stopped: four steps, the rest dropped
  EXPECT_EQ(stalled.run, 4u);
  EXPECT_EQ(stalled.due, 601u);
  EXPECT_EQ(stalled.dropped, 597u);
}

}  // namespace
