// Sealed datagrams: round trip, tampering, wrong key, replay window.
#include <algorithm>
#include <random>
#include <vector>

#include <gtest/gtest.h>

#include "vw/net/datagram.hpp"
#include "vw/net/frames.hpp"

namespace {

using namespace vw::net;
using Bytes = std::vector<std::uint8_t>;

TEST(ProtocolDatagram, SealOpenRoundTrip) {
  const auto key = SessionKey::random();
  const auto other = SessionKey::random();
  EXPECT_NE(key, other);
  const Bytes payload = build_ping({.client_time_us = 42});
  auto d = seal(key, Direction::ClientToServer, 77, 5, payload);
  ASSERT_TRUE(d);
  EXPECT_EQ(d->size(), kDatagramHeaderBytes + payload.size() + kDatagramTagBytes);
  auto id = peek_client_id(*d);
  ASSERT_TRUE(id);
  EXPECT_EQ(*id, 77u);
  auto o = open(key, Direction::ClientToServer, *d);
  ASSERT_TRUE(o) << o.error().message;
  EXPECT_EQ(o->payload, payload);
  EXPECT_EQ(o->header.sequence, 5u);
  EXPECT_EQ(o->header.client_id, 77u);
  ASSERT_TRUE(open_message(o->payload));
  // The payload is encrypted: the envelope's identifier does not appear in the clear.
  const Bytes clear(payload.begin() + 4, payload.begin() + 8);
  EXPECT_EQ(std::search(d->begin(), d->end(), clear.begin(), clear.end()), d->end());
}

TEST(ProtocolDatagram, EveryTamperedByteIsRejected) {
  const auto key = SessionKey::random();
  const Bytes payload = build_ack(9);
  auto d = seal(key, Direction::ServerToClient, 3, 100, payload);
  ASSERT_TRUE(d);
  for (std::size_t i = 0; i < d->size(); ++i) {
    Bytes t = *d;
    t[i] ^= 0x01;
    auto o = open(key, Direction::ServerToClient, t);
    ASSERT_FALSE(o) << "byte " << i;
    if (i >= 4) {
      EXPECT_EQ(o.error().fault, DatagramFault::BadTag) << "byte " << i;
    }
  }
  Bytes bad_magic = *d;
  bad_magic[0] = 'X';
  EXPECT_EQ(open(key, Direction::ServerToClient, bad_magic).error().fault, DatagramFault::BadMagic);
  Bytes bad_version = *d;
  bad_version[2] = 9;
  EXPECT_EQ(open(key, Direction::ServerToClient, bad_version).error().fault,
            DatagramFault::BadVersion);
  EXPECT_EQ(open(key, Direction::ClientToServer, *d).error().fault, DatagramFault::WrongDirection);
  EXPECT_EQ(open(SessionKey::random(), Direction::ServerToClient, *d).error().fault,
            DatagramFault::BadTag);
  EXPECT_EQ(open(key, Direction::ServerToClient, std::span(*d).first(35)).error().fault,
            DatagramFault::TooShort);
  EXPECT_EQ(open(key, Direction::ServerToClient, Bytes(kMaxDatagramBytes + 1, 0)).error().fault,
            DatagramFault::TooLong);
}

TEST(ProtocolDatagram, SizeLimit) {
  const auto key = SessionKey::random();
  EXPECT_TRUE(seal(key, Direction::ServerToClient, 1, 1, Bytes(kMaxDatagramPayload, 1)));
  EXPECT_FALSE(seal(key, Direction::ServerToClient, 1, 1, Bytes(kMaxDatagramPayload + 1, 1)));
  auto d = seal(key, Direction::ServerToClient, 1, 1, Bytes(kMaxDatagramPayload, 1));
  EXPECT_EQ(d->size(), kMaxDatagramBytes);
  EXPECT_TRUE(open(key, Direction::ServerToClient, *d));
}

TEST(ProtocolDatagram, ReplayedAndTooOldAreRejected) {
  const auto key = SessionKey::random();
  ReplayWindow window;
  auto make = [&](std::uint64_t seq) {
    return *seal(key, Direction::ClientToServer, 1, seq, build_ack(1));
  };
  ASSERT_TRUE(open(key, Direction::ClientToServer, make(1000), &window));
  EXPECT_EQ(open(key, Direction::ClientToServer, make(1000), &window).error().fault,
            DatagramFault::Replayed);
  ASSERT_TRUE(open(key, Direction::ClientToServer, make(990), &window));  // late but fresh
  EXPECT_EQ(open(key, Direction::ClientToServer, make(990), &window).error().fault,
            DatagramFault::Replayed);
  EXPECT_EQ(open(key, Direction::ClientToServer, make(1000 - 256), &window).error().fault,
            DatagramFault::TooOld);
  ASSERT_TRUE(open(key, Direction::ClientToServer, make(1000 - 255), &window));
  // A spoofed datagram with a fresh number does not advance the window.
  Bytes spoof = *seal(SessionKey::random(), Direction::ClientToServer, 1, 5000, build_ack(1));
  EXPECT_EQ(open(key, Direction::ClientToServer, spoof, &window).error().fault,
            DatagramFault::BadTag);
  EXPECT_EQ(window.newest(), 1000u);
  ASSERT_TRUE(open(key, Direction::ClientToServer, make(1001), &window));
}

TEST(ProtocolDatagram, ReplayWindowSlides) {
  ReplayWindow w;
  EXPECT_TRUE(w.empty());
  EXPECT_EQ(w.accept(0), ReplayWindow::Verdict::Fresh);
  EXPECT_EQ(w.accept(0), ReplayWindow::Verdict::Replayed);
  for (std::uint64_t s = 1; s < 2000; s += 3) EXPECT_EQ(w.accept(s), ReplayWindow::Verdict::Fresh);
  // Every number in the window that was not sent is still fresh; sent ones are replays.
  const std::uint64_t newest = w.newest();
  for (std::uint64_t s = newest - 255; s <= newest; ++s) {
    const bool sent = (s - 1) % 3 == 0;
    EXPECT_EQ(w.check(s), sent ? ReplayWindow::Verdict::Replayed : ReplayWindow::Verdict::Fresh)
        << s;
  }
  EXPECT_EQ(w.check(newest - 256), ReplayWindow::Verdict::TooOld);
  EXPECT_EQ(w.accept(newest + 1000), ReplayWindow::Verdict::Fresh);  // a jump clears it
  EXPECT_EQ(w.check(newest + 1000 - 5), ReplayWindow::Verdict::Fresh);
  EXPECT_EQ(w.check(newest), ReplayWindow::Verdict::TooOld);
}

TEST(ProtocolDatagram, RandomBytesNeverCrashOpen) {
  const auto key = SessionKey::random();
  std::mt19937 rng(99);
  ReplayWindow window;
  auto good = *seal(key, Direction::ServerToClient, 1, 1, build_ack(1));
  for (int i = 0; i < 4000; ++i) {
    Bytes b;
    if (i % 2) {
      b.resize(rng() % 1300);
      for (auto& x : b) x = static_cast<std::uint8_t>(rng());
      if (b.size() > 4) {
        b[0] = 'V';
        b[1] = 'W';
        b[2] = 1;
        b[3] = 1;
      }
    } else {
      b = good;
      b[rng() % b.size()] = static_cast<std::uint8_t>(rng());
      if (b == good) continue;
    }
    (void)peek_client_id(b);
    EXPECT_FALSE(open(key, Direction::ServerToClient, b, &window));
  }
}

}  // namespace
