// TCP framing, envelope verification, builders and semantic checks.
#include <cmath>
#include <cstring>
#include <limits>
#include <random>
#include <vector>

#include <gtest/gtest.h>

#include "vw/net/frames.hpp"

namespace {

using namespace vw::net;
using Bytes = std::vector<std::uint8_t>;

std::vector<Bytes> sample_envelopes() {
  std::vector<Bytes> out;
  out.push_back(build_hello({.client_name = "bot-1", .auth_token = "secret"}));
  WelcomeInfo w;
  w.client_id = 0x1234567890abcdefull;
  out.push_back(build_welcome(w));
  const CatalogueEntryInfo entries[] = {{.model_id = 1, .entity = 0, .name = "floor"},
                                        {.model_id = 2, .entity = 1, .name = "cube"}};
  const std::uint64_t removed[] = {9};
  out.push_back(build_catalogue(3, entries, removed));
  const std::uint64_t hashes[] = {11, 12};
  out.push_back(build_mesh_request(hashes));
  const float verts[] = {0, 0, 0, 1, 0, 0, 0, 1, 0};
  const std::uint32_t idx[] = {0, 1, 2};
  const MeshDataInfo meshes[] = {{.hash = 11, .vertices = verts, .indices = idx}};
  out.push_back(build_meshes(meshes));
  const std::uint8_t data[] = {0};
  out.push_back(build_snapshot({.tick = 5, .baseline_tick = 4, .body_count = 0, .data = data}));
  out.push_back(build_ack(5));
  out.push_back(build_input({.sequence = 1, .client_time_us = 99}));
  out.push_back(build_command({.kind = vw::proto::CommandKind::Grab, .target = 3}));
  out.push_back(build_correction({.input_sequence = 1, .reason = "into a wall"}));
  out.push_back(build_error(vw::proto::ErrorCode::RateLimited, "too many inputs", false));
  out.push_back(build_ping({.client_time_us = 123}));
  out.push_back(build_pong({.client_time_us = 123, .server_time_us = 456, .server_tick = 7}));
  out.push_back(build_bye("done"));
  const std::uint8_t kx[32] = {1, 2, 3};
  out.push_back(build_accept(kx));
  out.push_back(build_challenge(0x1122334455667788ull));
  out.push_back(build_challenge_response(0x1122334455667788ull));
  return out;
}

TEST(ProtocolFrames, EveryBuilderOpensAndChecks) {
  const auto envs = sample_envelopes();
  ASSERT_EQ(envs.size(), 17u);
  for (const auto& e : envs) {
    auto env = open_message(e);
    ASSERT_TRUE(env.has_value()) << env.error().message;
  }
  auto w = open_message(envs[1]);
  ASSERT_TRUE(w);
  const auto* welcome = (*w)->message_as_Welcome();
  ASSERT_NE(welcome, nullptr);
  EXPECT_EQ(welcome->client_id(), 0x1234567890abcdefull);
  EXPECT_EQ(welcome->position_bits(), 21);
  EXPECT_EQ(welcome->rotation_bits(), 13);
  auto c = open_message(envs[2]);
  ASSERT_TRUE(c);
  EXPECT_EQ((*c)->message_as_Catalogue()->entries()->Get(1)->entity(), 1u);
  auto p = open_message(envs[12]);
  ASSERT_TRUE(p);
  EXPECT_EQ((*p)->message_as_Pong()->server_time_us(), 456u);
  EXPECT_EQ(message_name((*p)->message_type()), "Pong");
}

TEST(ProtocolFrames, SplitFeedsAtEveryByteBoundary) {
  const auto envs = sample_envelopes();
  Bytes stream;
  for (const auto& e : envs) ASSERT_TRUE(append_frame(stream, e));
  // Two feeds split at every position, and one byte at a time.
  for (std::size_t cut = 0; cut <= stream.size(); ++cut) {
    FrameReader reader;
    std::vector<Bytes> got;
    ASSERT_TRUE(reader.feed(std::span(stream).first(cut)));
    while (auto p = reader.pop()) got.emplace_back(p->begin(), p->end());
    ASSERT_TRUE(reader.feed(std::span(stream).subspan(cut)));
    while (auto p = reader.pop()) got.emplace_back(p->begin(), p->end());
    ASSERT_EQ(got, envs) << "cut at " << cut;
    EXPECT_EQ(reader.buffered(), 0u);
  }
  FrameReader reader;
  std::vector<Bytes> got;
  for (std::uint8_t b : stream) {
    ASSERT_TRUE(reader.feed(std::span(&b, 1)));
    while (auto p = reader.pop()) got.emplace_back(p->begin(), p->end());
  }
  EXPECT_EQ(got, envs);
}

TEST(ProtocolFrames, OversizeAndEmptyHeadersAreStickyErrors) {
  FrameReader reader(kMaxClientFrameBytes);
  const std::uint32_t big = kMaxClientFrameBytes + 1;
  std::uint8_t header[4];
  std::memcpy(header, &big, 4);  // the test host is little-endian, as the wire
  // The first three bytes say nothing yet; the fourth makes the frame oversize.
  ASSERT_TRUE(reader.feed(std::span(header, 3)));
  auto r = reader.feed(std::span(header + 3, 1));
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("more than the limit"), std::string::npos) << r.error().message;
  EXPECT_TRUE(reader.failed());
  EXPECT_FALSE(reader.pop());
  const std::uint8_t more[] = {1, 2, 3};
  EXPECT_FALSE(reader.feed(more));  // sticky

  FrameReader empty;
  const std::uint8_t zero[4] = {0, 0, 0, 0};
  auto z = empty.feed(zero);
  ASSERT_FALSE(z);
  EXPECT_NE(z.error().message.find("empty"), std::string::npos);

  // An oversize header behind a good frame: the good frame is still delivered first.
  Bytes stream;
  ASSERT_TRUE(append_frame(stream, build_ping({})));
  stream.insert(stream.end(), header, header + 4);
  FrameReader after(kMaxClientFrameBytes);
  EXPECT_FALSE(after.feed(stream));
  EXPECT_TRUE(after.failed());
  auto first = after.pop();
  ASSERT_TRUE(first);
  EXPECT_TRUE(open_message(*first));
  EXPECT_FALSE(after.pop());

  EXPECT_FALSE(frame(Bytes{}));
  EXPECT_FALSE(frame(Bytes(kMaxFrameBytes + 1, 0)));
}

TEST(ProtocolFrames, BufferingIsBounded) {
  // A trickle of a maximal frame never holds more than that frame.
  FrameReader reader(1024);
  Bytes payload(1024, 0xab);
  auto framed = frame(payload, 1024);
  ASSERT_TRUE(framed);
  for (std::size_t i = 0; i < framed->size(); i += 100) {
    const std::size_t n = std::min<std::size_t>(100, framed->size() - i);
    ASSERT_TRUE(reader.feed(std::span(*framed).subspan(i, n)));
    EXPECT_LE(reader.buffered(), 1024u + kFrameHeaderBytes);
  }
  auto p = reader.pop();
  ASSERT_TRUE(p);
  EXPECT_EQ(p->size(), 1024u);
}

TEST(ProtocolFrames, VerifierRejectsTruncatedCorruptAndForeignBuffers) {
  for (const auto& e : sample_envelopes()) {
    // The last few bytes may be alignment padding nothing points to; every real cut fails.
    for (std::size_t cut = 0; cut + 7 < e.size(); ++cut) {
      EXPECT_FALSE(open_envelope(std::span(e).first(cut))) << "cut at " << cut;
    }
  }
  auto ping = build_ping({.client_time_us = 1});
  Bytes wrong_id = ping;
  wrong_id[4] = 'X';
  auto r = open_envelope(wrong_id);
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("VWLD"), std::string::npos);
  Bytes bad_root = ping;
  bad_root[0] = 0xff;
  bad_root[1] = 0xff;
  EXPECT_FALSE(open_envelope(bad_root));
  // Oversize: a valid envelope larger than the limit the caller passes.
  EXPECT_FALSE(open_envelope(ping, ping.size() - 1));
  // A non-Meshes message over 1 MiB is refused by open_message even under the mesh limit.
  std::vector<vw::net::CatalogueEntryInfo> many(20000);
  for (std::size_t i = 0; i < many.size(); ++i) {
    many[i].model_id = i + 1;
    many[i].name = std::string(40, 'n');
  }
  auto big = build_catalogue(1, many);
  ASSERT_GT(big.size(), kMaxFrameBytes);
  ASSERT_TRUE(open_envelope(big));
  EXPECT_FALSE(open_message(big));
}

TEST(ProtocolFrames, WrongVersionAndSemanticErrorsNameTheField) {
  auto hello = open_message(build_hello({.protocol_version = 1}));
  ASSERT_FALSE(hello);
  EXPECT_NE(hello.error().message.find("protocol_version"), std::string::npos);

  InputInfo in;
  in.head.q = vw::Quat{0.5f, 0, 0, 0};
  auto bad = open_message(build_input(in));
  ASSERT_FALSE(bad);
  EXPECT_NE(bad.error().message.find("Input.head.q is not a unit quaternion"), std::string::npos)
      << bad.error().message;

  InputInfo nan;
  nan.right_hand.p.y = std::numeric_limits<float>::quiet_NaN();
  auto n = open_message(build_input(nan));
  ASSERT_FALSE(n);
  EXPECT_NE(n.error().message.find("Input.right_hand.p"), std::string::npos);

  const float verts[] = {0, 0, 0, 1, 0, 0, 0, 1, 0};
  const std::uint32_t idx[] = {0, 1, 3};
  const MeshDataInfo meshes[] = {{.hash = 1, .vertices = verts, .indices = idx}};
  auto m = open_message(build_meshes(meshes));
  ASSERT_FALSE(m);
  EXPECT_NE(m.error().message.find("indices[2]"), std::string::npos);

  const std::uint8_t data[] = {0};
  EXPECT_FALSE(open_message(build_snapshot({.tick = 0, .data = data})));
  EXPECT_FALSE(open_message(build_snapshot({.tick = 3, .part = 1, .part_count = 1, .data = data})));
  EXPECT_FALSE(open_message(build_snapshot({.tick = 3, .baseline_tick = 3, .data = data})));

  WelcomeInfo w;
  w.codec.rotation_bits = 2;
  EXPECT_FALSE(open_message(build_welcome(w)));
  EXPECT_FALSE(open_message(build_hello({.client_name = std::string(100, 'x')})));
  const std::uint8_t short_key[31] = {};
  auto kx = open_message(build_hello({.key_exchange = {short_key, short_key + 31}}));
  ASSERT_FALSE(kx);
  EXPECT_NE(kx.error().message.find("Hello.key_exchange"), std::string::npos);
  EXPECT_FALSE(open_message(build_accept(short_key)));
}

TEST(ProtocolFrames, RandomBytesNeverCrashTheReaderOrTheVerifier) {
  std::mt19937 rng(12345);
  const auto envs = sample_envelopes();
  int opened = 0;
  for (int iter = 0; iter < 4000; ++iter) {
    Bytes b;
    if (iter % 2 == 0) {
      b.resize(rng() % 300);
      for (auto& x : b) x = static_cast<std::uint8_t>(rng());
      if (b.size() >= 8 && iter % 4 == 0) std::memcpy(b.data() + 4, "VWLD", 4);
    } else {  // mutate a valid envelope: flips, cuts, splices
      b = envs[rng() % envs.size()];
      const int flips = 1 + static_cast<int>(rng() % 4);
      for (int f = 0; f < flips; ++f) b[rng() % b.size()] = static_cast<std::uint8_t>(rng());
      if (rng() % 4 == 0) b.resize(rng() % (b.size() + 1));
    }
    if (auto env = open_message(b)) ++opened;
    FrameReader reader(4096);
    (void)reader.feed(b);
    while (auto p = reader.pop()) (void)open_message(*p);
  }
  // Most mutations are refused; some survive as other valid messages. Neither crashes.
  EXPECT_LT(opened, 4000);
}

}  // namespace
