// The fuzz targets' committed inputs, replayed through the decoders in the test suite (and so
// under ASan + UBSan in CI): the seed corpus (fuzz/corpus/, real messages and files, which must
// decode) and every input that once crashed a target (fuzz/regressions/<target>/, which must
// now be handled).
#include <algorithm>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "../fuzz/pose_script.hpp"
#include "../fuzz/session_script.hpp"
#include "../fuzz/slot_script.hpp"
#include "vw/net/datagram.hpp"
#include "vw/net/frames.hpp"
#include "vw/net/snapshot.hpp"
#include "vw/server/http.hpp"

namespace {

namespace fs = std::filesystem;
using Bytes = std::vector<std::uint8_t>;

Bytes read_bytes(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return Bytes(std::istreambuf_iterator<char>(in), {});
}

// Every file of fuzz/<kind>/<target>/, sorted (empty when the folder does not exist).
std::vector<fs::path> inputs(const std::string& kind, const std::string& target) {
  std::vector<fs::path> out;
  const fs::path dir = fs::path(VW_FUZZ_DIR) / kind / target;
  if (!fs::is_directory(dir)) return out;
  for (const auto& e : fs::directory_iterator(dir)) {
    if (e.is_regular_file()) out.push_back(e.path());
  }
  std::sort(out.begin(), out.end());
  return out;
}

std::vector<Bytes> frames_of(std::span<const std::uint8_t> stream) {
  vw::net::FrameReader reader(16 + std::size_t{stream[0]} * 64);  // fuzz_frames.cpp's layout
  std::vector<Bytes> out;
  if (!reader.feed(stream.subspan(1))) return out;
  while (auto p = reader.pop()) out.emplace_back(p->begin(), p->end());
  return out;
}

TEST(FuzzCorpus, EnvelopeAndFrameSeedsOpenAndCheck) {
  const auto envs = inputs("corpus", "envelope");
  ASSERT_GE(envs.size(), 10u) << "regenerate with bash scripts/fuzz.sh --corpus";
  for (const auto& p : envs) {
    const Bytes b = read_bytes(p);
    auto env = vw::net::open_message(b);
    EXPECT_TRUE(env.has_value()) << p << ": " << env.error().message;
  }
  const auto streams = inputs("corpus", "frames");
  ASSERT_FALSE(streams.empty());
  for (const auto& p : streams) {
    const auto payloads = frames_of(read_bytes(p));
    EXPECT_FALSE(payloads.empty()) << p;
    for (const auto& e : payloads) EXPECT_TRUE(vw::net::open_message(e).has_value()) << p;
  }
}

TEST(FuzzCorpus, DatagramSeedsOpenWithTheFuzzKey) {
  const auto key = *vw::net::SessionKey::from_bytes(vwfuzz::fuzz_key());
  const auto seeds = inputs("corpus", "datagram");
  ASSERT_FALSE(seeds.empty());
  for (const auto& p : seeds) {
    const Bytes b = read_bytes(p);
    const bool opened = vw::net::open(key, vw::net::Direction::ClientToServer, b).has_value() ||
                        vw::net::open(key, vw::net::Direction::ServerToClient, b).has_value();
    EXPECT_TRUE(opened) << p;
  }
}

TEST(FuzzCorpus, SnapshotSeedsCompleteEveryTick) {
  const auto seeds = inputs("corpus", "snapshot");
  ASSERT_EQ(seeds.size(), 3u);
  for (const auto& p : seeds) {
    const Bytes b = read_bytes(p);
    vwfuzz::Records records(b);
    std::optional<vw::net::SnapshotReceiver> receiver;
    while (auto rec = records.next()) {
      if (!receiver) {
        vw::net::ReceiverConfig rc;
        rc.codec.exact = (rec->tag & 1) != 0;  // fuzz_snapshot.cpp's layout
        rc.as_of = (rec->tag & 2) != 0;
        receiver.emplace(rc);
      }
      const Bytes envelope(rec->bytes.begin(), rec->bytes.end());  // aligned, as received
      EXPECT_EQ(receiver->apply_envelope(envelope), vw::net::PartStatus::Completed)
          << p << ": " << receiver->last_error();
    }
    ASSERT_TRUE(receiver);
    EXPECT_EQ(receiver->latest_complete_tick(), 3u) << p;
  }
}

TEST(FuzzCorpus, SessionSeedsStreamAndCompleteTicks) {
  const auto seeds = inputs("corpus", "client_session");
  ASSERT_EQ(seeds.size(), 2u);
  for (const auto& p : seeds) {
    const auto run = vwfuzz::run_session_script(read_bytes(p));
    EXPECT_TRUE(run.streamed) << p;
    EXPECT_EQ(run.ticks_completed, 3u) << p;
    EXPECT_EQ(run.state, vw::client::SessionState::Closed) << p << ": the seed ends with Bye";
  }
}

// The server slot's seeds (slot_script.hpp traps on a broken invariant): the scripts join,
// validate an address when the server streams by UDP and end with Bye; the refusals end with
// Malformed (a second Hello); the two timeouts with Timeout.
TEST(FuzzCorpus, SlotSeedsJoinValidateAndClose) {
  using vw::proto::ErrorCode;
  const auto seeds = inputs("corpus", "slot");
  ASSERT_EQ(seeds.size(), 10u) << "regenerate with bash scripts/fuzz.sh --corpus";
  for (const auto& p : seeds) {
    const std::string name = p.filename().string();
    const auto run = vwfuzz::run_slot_script(read_bytes(p));
    EXPECT_TRUE(run.closed) << name;
    if (name.starts_with("script_")) {
      EXPECT_TRUE(run.accepted && run.active) << name;
      if (name.ends_with("_udp")) {
        EXPECT_TRUE(run.validated) << name;
      }
      EXPECT_EQ(run.close_code, ErrorCode::None) << name << ": the script ends with Bye";
    } else if (name.starts_with("refusals_")) {
      EXPECT_TRUE(run.accepted) << name;
      EXPECT_EQ(run.close_code, ErrorCode::Malformed) << name;
    } else {
      EXPECT_EQ(run.accepted, name == "idle_timeout") << name;
      EXPECT_EQ(run.close_code, ErrorCode::Timeout) << name;
    }
  }
}

TEST(FuzzCorpus, HttpSeedsParseComplete) {
  const auto seeds = inputs("corpus", "http");
  ASSERT_FALSE(seeds.empty());
  for (const auto& p : seeds) {
    const Bytes b = read_bytes(p);
    const auto parsed = vw::server::http::parse_request(
        std::string_view(reinterpret_cast<const char*>(b.data()), b.size()));
    EXPECT_EQ(parsed.status, vw::server::http::Parse::Complete) << p;
  }
}

// Inputs that crashed the client session under UBSan (the asan preset reports them), recorded
// under protocol 1: a payload after an odd-length frame at an odd address, and one at 4 mod 8
// after its frame header (read in place by FlatBuffers; now from an aligned copy); a Catalogue
// whose `removed` vector of 64-bit ids sits at 4 mod 8 (the Verifier checks 4-byte alignment
// only; now read bytewise); a Welcome without its optional spawn pose (now the origin). Under
// protocol 2 a plain Welcome is refused at the handshake, so they are replayed for crashes only;
// the odd-address case is rebuilt for protocol 2 below.
TEST(FuzzRegressions, ClientSessionCrashInputsAreHandled) {
  const auto input = inputs("regressions", "client_session");
  // and render_time_overflow, server_time_past_int64: test_client_interpolation.cpp
  ASSERT_EQ(input.size(), 6u);
  for (const auto& p : input) (void)vwfuzz::run_session_script(read_bytes(p));
}

// fuzz_slot: a datagram sealed with all-zero keys before the Hello was opened by a slot that
// had no keys yet (all zero too), and answered with a Challenge to its source; now dropped.
TEST(FuzzRegressions, SlotDropsADatagramBeforeAccept) {
  const auto input = inputs("regressions", "slot");
  ASSERT_EQ(input.size(), 2u);  // and world_sends_a_challenge, below
  ASSERT_EQ(input[0].filename(), "datagram_before_accept");
  const auto run = vwfuzz::run_slot_script(read_bytes(input[0]));
  EXPECT_FALSE(run.accepted);
  EXPECT_FALSE(run.validated);
  EXPECT_FALSE(run.closed);  // a datagram says nothing about the slot
}

// fuzz_slot's own script once let its world send a fuzzed Challenge, which the slot had not
// counted (a harness fault): the script must run it through without tripping its checks.
TEST(FuzzRegressions, SlotScriptsWorldSendsNoChallenge) {
  const auto input = inputs("regressions", "slot");
  ASSERT_EQ(input.size(), 2u);
  ASSERT_EQ(input[1].filename(), "world_sends_a_challenge");
  (void)vwfuzz::run_slot_script(read_bytes(input[1]));
}

// Protocol 2: a non-fatal plain Error of odd length and the Accept in one TCP read, so that the
// Accept's payload sits at an odd address; then the sealed rest of the udp seed. It streams.
TEST(FuzzRegressions, APlainFrameAtAnOddAddressIsReadFromACopy) {
  const auto seeds = inputs("corpus", "client_session");
  ASSERT_FALSE(seeds.empty());
  const Bytes seed = read_bytes(seeds.back());
  vwfuzz::Records records(seed);
  auto first = records.next();  // the seed's plain Accept
  ASSERT_TRUE(first && first->tag == 0);
  auto error = vw::net::build_error(vw::proto::ErrorCode::RateLimited, "slow", false);
  if (error.size() % 2 == 0) error.push_back(0);  // trailing bytes past the root are allowed
  auto chunk = *vw::net::frame(error);
  chunk.insert(chunk.end(), first->bytes.begin(), first->bytes.end());
  Bytes input{0, static_cast<std::uint8_t>(chunk.size() & 0xff),
              static_cast<std::uint8_t>(chunk.size() >> 8)};
  input.insert(input.end(), chunk.begin(), chunk.end());
  const std::size_t consumed = 3 + first->bytes.size();
  input.insert(input.end(), seed.begin() + static_cast<std::ptrdiff_t>(consumed), seed.end());
  const auto run = vwfuzz::run_session_script(input);
  EXPECT_TRUE(run.streamed);
  EXPECT_EQ(run.ticks_completed, 3u);
}

// A delta record flagging the position as changed, with every axis delta zero, was accepted;
// re-encoded (nothing changed) it gave the record the reader refuses. Now refused too.
TEST(FuzzRegressions, FlaggedButUnchangedPoseDeltaIsRefused) {
  const auto input = inputs("regressions", "pose_codec");
  ASSERT_EQ(input.size(), 1u);
  const Bytes b = read_bytes(input.front());
  EXPECT_TRUE(vwfuzz::pose_records_hold(b.data(), b.size()));
  for (const auto& p : inputs("corpus", "pose_codec")) {
    const Bytes seed = read_bytes(p);
    EXPECT_TRUE(vwfuzz::pose_records_hold(seed.data(), seed.size())) << p;
  }
}

}  // namespace
