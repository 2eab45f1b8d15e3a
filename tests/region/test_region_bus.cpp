// The bus (server/src/region/bus.cpp) and the directory (directory.cpp) against a real
// nats-server: publish/subscribe, reconnection after the server restarts, compare-and-set in
// the JetStream key-value bucket, registration, heartbeats, lapses and takeover by one standby.
#include <chrono>
#include <thread>

#include <gtest/gtest.h>

#include "region/nats_process.hpp"
#include "vw/server/region/bus.hpp"
#include "vw/server/region/directory.hpp"

namespace {

using namespace vw::server::region;

std::unique_ptr<Bus> connect(const vwtest::NatsServer& nats, const std::string& name) {
  BusOptions o;
  o.url = nats.url();
  o.name = name;
  o.reconnect_wait = 0.05;
  auto bus = Bus::connect(o);
  EXPECT_TRUE(bus) << bus.error().message;
  return bus ? std::move(*bus) : nullptr;
}

std::vector<std::uint8_t> bytes(const std::string& s) {
  return {s.begin(), s.end()};
}

// Drains `bus` until `count` messages came or 5 s passed.
std::vector<BusMessage> receive(Bus& bus, std::size_t count) {
  std::vector<BusMessage> got;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(5);
  while (got.size() < count && std::chrono::steady_clock::now() < deadline) {
    bus.wait(0.05);
    for (auto& m : bus.drain()) got.push_back(std::move(m));
  }
  return got;
}

std::int64_t wall_ns() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(
             std::chrono::system_clock::now().time_since_epoch())
      .count();
}

// A nats-server and two connections to it, "a" and "b".
class BusPair : public ::testing::Test {
 protected:
  vwtest::NatsServer nats;
  std::unique_ptr<Bus> a, b;
  void SetUp() override {
    VW_REQUIRE_NATS(nats);
    a = connect(nats, "a");
    b = connect(nats, "b");
    ASSERT_TRUE(a && b);
  }
};

TEST_F(BusPair, DeliversPublishedMessagesInOrderAndCountsTheirBytes) {
  ASSERT_TRUE(b->subscribe("vw.test.>"));
  ASSERT_TRUE(b->flush());
  for (int i = 0; i < 100; ++i) {
    ASSERT_TRUE(a->publish("vw.test.m" + std::to_string(i % 3), bytes("msg" + std::to_string(i))));
  }
  ASSERT_TRUE(a->publish("vw.other", bytes("not subscribed")));
  ASSERT_TRUE(a->flush());
  const auto got = receive(*b, 100);
  ASSERT_EQ(got.size(), 100u);
  std::uint64_t size = 0;
  for (int i = 0; i < 100; ++i) {
    EXPECT_EQ(got[i].subject, "vw.test.m" + std::to_string(i % 3));
    EXPECT_EQ(got[i].data, bytes("msg" + std::to_string(i)));
    size += got[i].data.size();
  }
  EXPECT_TRUE(b->drain().empty());
  EXPECT_EQ(a->stats().messages_out, 101u);
  EXPECT_EQ(b->stats().messages_in, 100u);
  EXPECT_EQ(b->stats().bytes_in, size);
  EXPECT_TRUE(a->stats().connected);
}

TEST(RegionBus, NoServerIsAnErrorNamingTheUrlAndTheFix) {
  BusOptions o;
  o.url = "nats://127.0.0.1:1";  // nothing listens on port 1
  o.connect_timeout = 0.5;
  auto bus = Bus::connect(o);
  ASSERT_FALSE(bus);
  EXPECT_NE(bus.error().message.find("--nats nats://127.0.0.1:1"), std::string::npos)
      << bus.error().message;
  EXPECT_NE(bus.error().message.find("nats-server -js"), std::string::npos);
}

TEST_F(BusPair, ReconnectsWhenTheNatsServerComesBackAndKeepsItsSubscriptionsAndBucket) {
  ASSERT_TRUE(b->subscribe("vw.test"));
  ASSERT_TRUE(a->open_bucket("vw_test"));
  ASSERT_TRUE(a->kv_create("k", "before"));
  const int port = nats.port();
  nats.stop();
  const std::string restarted = nats.start(port);
  ASSERT_TRUE(restarted.empty()) << restarted;
  // Published until the reconnected subscriber has one (bounded: 5 s).
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(5);
  bool arrived = false;
  while (!arrived && std::chrono::steady_clock::now() < deadline) {
    (void)a->publish("vw.test", bytes("after"));
    arrived = b->wait(0.1);
  }
  ASSERT_TRUE(arrived);
  EXPECT_EQ(b->drain().front().data, bytes("after"));
  // libnats tells of the reconnection on its own thread, maybe after the first message through.
  for (int i = 0; i < 100 && (a->stats().reconnects == 0 || b->stats().reconnects == 0); ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  EXPECT_GE(a->stats().reconnects, 1u);
  EXPECT_GE(b->stats().reconnects, 1u);
  auto kept = a->kv_get("k");
  ASSERT_TRUE(kept) << kept.error().message;
  ASSERT_TRUE(*kept);
  EXPECT_EQ((*kept)->value, "before");  // file storage: the bucket survives the restart
}

TEST_F(BusPair, KeyValueCreateAndUpdateAreCompareAndSet) {
  ASSERT_TRUE(a->open_bucket("vw_test"));
  ASSERT_TRUE(b->open_bucket("vw_test"));
  auto none = a->kv_get("k");
  ASSERT_TRUE(none);
  EXPECT_FALSE(*none);
  auto first = a->kv_create("k", "a1");
  ASSERT_TRUE(first && *first);
  auto again = b->kv_create("k", "b1");
  ASSERT_TRUE(again) << again.error().message;
  EXPECT_FALSE(*again);  // exists
  // Both read revision r; only the first update at r is written.
  const std::uint64_t r = **first;
  auto win = b->kv_update("k", "b2", r);
  ASSERT_TRUE(win && *win);
  auto lose = a->kv_update("k", "a2", r);
  ASSERT_TRUE(lose) << lose.error().message;
  EXPECT_FALSE(*lose);
  auto now = a->kv_get("k");
  ASSERT_TRUE(now && *now);
  EXPECT_EQ((*now)->value, "b2");
  EXPECT_EQ((*now)->revision, **win);
  auto keys = a->kv_keys();
  ASSERT_TRUE(keys);
  EXPECT_EQ(*keys, std::vector<std::string>{"k"});
}

TEST_F(BusPair, DirectoryHasOneOwnerPerRegionHeartbeatsAndATakeoverFencesTheOldOwner) {
  Directory da(*a, "server-a", 3.0), db(*b, "server-b", 3.0);
  ASSERT_TRUE(da.open());
  ASSERT_TRUE(db.open());
  auto got = da.acquire("west", "127.0.0.1:7001", 0.5, wall_ns());
  ASSERT_TRUE(got) << got.error().message;
  ASSERT_TRUE(da.heartbeat(0.7));
  auto refused = db.acquire("west", "127.0.0.1:7002", 0.0, wall_ns());
  ASSERT_FALSE(refused);
  EXPECT_NE(refused.error().message.find("already served by server-a at 127.0.0.1:7001"),
            std::string::npos)
      << refused.error().message;
  EXPECT_NE(refused.error().message.find("--standby"), std::string::npos);
  // Live: a standby does not take it.
  auto early = db.claim_if_lapsed("west", "127.0.0.1:7002", wall_ns());
  ASSERT_TRUE(early);
  EXPECT_FALSE(*early);
  auto seen = db.lookup("west", wall_ns());
  ASSERT_TRUE(seen && *seen);
  EXPECT_EQ((*seen)->record.owner, "server-a");
  EXPECT_EQ((*seen)->record.beat, 2u);
  EXPECT_DOUBLE_EQ((*seen)->record.load, 0.7);
  EXPECT_FALSE((*seen)->lapsed);
  // Ten seconds on (time handed in): lapsed, and the standby takes it.
  const std::int64_t later = wall_ns() + 10'000'000'000;
  auto won = db.claim_if_lapsed("west", "127.0.0.1:7002", later);
  ASSERT_TRUE(won) << won.error().message;
  EXPECT_TRUE(*won);
  EXPECT_EQ(db.held(), std::optional<std::string>("west"));
  auto fenced = da.heartbeat(0.7);
  ASSERT_FALSE(fenced);
  EXPECT_NE(fenced.error().message.find("taken over"), std::string::npos);
  EXPECT_FALSE(da.held());
  ASSERT_TRUE(db.heartbeat(0.1));
  // A clean stop frees the region at once (no lapse to wait for).
  ASSERT_TRUE(db.release());
  EXPECT_FALSE(db.held());
  auto back = da.acquire("west", "127.0.0.1:7001", 0.5, wall_ns());
  ASSERT_TRUE(back) << back.error().message;
  ASSERT_TRUE(da.release());
  ASSERT_TRUE(db.acquire("west", "127.0.0.1:7002", 0.1, wall_ns()));
  auto all = da.list(wall_ns());
  ASSERT_TRUE(all);
  ASSERT_EQ(all->size(), 1u);
  EXPECT_EQ((*all)[0].record.owner, "server-b");
  EXPECT_EQ((*all)[0].record.address, "127.0.0.1:7002");
}

TEST(RegionDirectory, OfStandbysRacingForALapsedRegionExactlyOneWins) {
  vwtest::NatsServer nats;
  VW_REQUIRE_NATS(nats);
  auto owner = connect(nats, "owner");
  ASSERT_TRUE(owner);
  Directory d(*owner, "owner", 1.0);
  ASSERT_TRUE(d.open());
  ASSERT_TRUE(d.acquire("east", "127.0.0.1:7003", 0, wall_ns()));
  std::this_thread::sleep_for(std::chrono::milliseconds(1200));  // its heartbeat lapses
  constexpr int kStandbys = 4;
  std::vector<std::unique_ptr<Bus>> buses;
  std::vector<std::unique_ptr<Directory>> standbys;
  for (int i = 0; i < kStandbys; ++i) {
    buses.push_back(connect(nats, "standby" + std::to_string(i)));
    ASSERT_TRUE(buses.back());
    standbys.push_back(
        std::make_unique<Directory>(*buses.back(), "standby" + std::to_string(i), 1.0));
    ASSERT_TRUE(standbys.back()->open());
  }
  std::vector<int> won(kStandbys, -1);
  std::vector<std::thread> threads;
  for (int i = 0; i < kStandbys; ++i) {
    threads.emplace_back([&, i] {
      auto r =
          standbys[i]->claim_if_lapsed("east", "127.0.0.1:" + std::to_string(7100 + i), wall_ns());
      won[i] = r ? (*r ? 1 : 0) : -2;
    });
  }
  for (auto& t : threads) t.join();
  int winners = 0;
  for (int w : won) {
    EXPECT_GE(w, 0) << "a claim failed on the bus";
    winners += w == 1;
  }
  EXPECT_EQ(winners, 1);
  auto seen = d.lookup("east", wall_ns());
  ASSERT_TRUE(seen && *seen);
  EXPECT_NE((*seen)->record.owner, "owner");
  EXPECT_FALSE(d.heartbeat(0));
}

}  // namespace
