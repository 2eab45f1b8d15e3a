// Writes the seed corpus of every fuzz target (fuzz/corpus/<target>/) from real messages made
// with the project's own encoders, and copies the test data's world and model files.
//   fuzz_make_corpus fuzz/corpus tests/data     (scripts/fuzz.sh --corpus runs it)
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include "fuzz_input.hpp"
#include "vw/net/channel.hpp"
#include "vw/net/datagram.hpp"
#include "vw/net/frames.hpp"
#include "vw/net/pose_codec.hpp"
#include "vw/net/snapshot.hpp"
#include "vw/net/token.hpp"

namespace {

namespace fs = std::filesystem;
using namespace vw::net;
using Bytes = std::vector<std::uint8_t>;

fs::path g_out;

void write(const std::string& target, const std::string& name, const Bytes& bytes) {
  const fs::path dir = g_out / target;
  fs::create_directories(dir);
  std::ofstream(dir / name, std::ios::binary)
      .write(reinterpret_cast<const char*>(bytes.data()),
             static_cast<std::streamsize>(bytes.size()));
}

void append_record(Bytes& out, std::uint8_t tag, const Bytes& bytes) {
  out.push_back(tag);
  out.push_back(static_cast<std::uint8_t>(bytes.size() & 0xff));
  out.push_back(static_cast<std::uint8_t>(bytes.size() >> 8));
  out.insert(out.end(), bytes.begin(), bytes.end());
}

Bytes framed(const Bytes& envelope) {
  return *frame(envelope, kMaxMeshesFrameBytes);
}

vw::Pose pose_at(float t, std::uint32_t e) {
  vw::Pose p;
  p.p = {0.5f * float(e), 1.0f + 0.1f * t, -0.25f * t};
  const float h = 0.05f * t + 0.1f * float(e);
  p.q = {std::cos(h), 0, std::sin(h), 0};
  return p;
}

// Three ticks of three entities from a SnapshotSender, the second and third as deltas.
std::vector<Bytes> snapshot_parts(bool exact) {
  SenderConfig cfg;
  cfg.codec.exact = exact;
  SnapshotSender sender(cfg);
  std::vector<Bytes> out;
  for (std::uint32_t tick = 1; tick <= 3; ++tick) {
    std::vector<EntityPose> poses;
    for (std::uint32_t e = 0; e < 3; ++e) poses.push_back({e, pose_at(float(tick), e)});
    auto parts = sender.encode(tick, tick * 16'667, poses, kMaxDatagramPayload);
    for (auto& p : *parts) out.push_back(std::move(p));
    sender.acknowledge(tick);
  }
  return out;
}

// Welcome.snapshot_as_of: entity 0 at A, sent at C in tick 2 (never acknowledged), back at A in
// tick 3, which lists it in Snapshot.repeated.
std::vector<Bytes> repeated_parts() {
  SnapshotSender sender({.repeat_baseline = true});
  std::vector<Bytes> out;
  for (std::uint32_t tick = 1; tick <= 3; ++tick) {
    const std::vector<EntityPose> poses = {{0, pose_at(tick == 2 ? 2.0f : 1.0f, 0)},
                                           {1, pose_at(float(tick), 1)}};
    auto parts = sender.encode(tick, tick * 16'667, poses, kMaxDatagramPayload);
    for (auto& p : *parts) out.push_back(std::move(p));
    if (tick == 1) sender.acknowledge(tick);
  }
  return out;
}

std::vector<Bytes> sample_envelopes() {
  std::vector<Bytes> out;
  out.push_back(build_hello({.client_name = "bot-1", .auth_token = "secret"}));
  WelcomeInfo w;
  w.client_id = 7;
  w.udp_port = 28778;
  out.push_back(build_welcome(w));
  const CatalogueEntryInfo entries[] = {{.model_id = 1, .entity = 0, .name = "floor"},
                                        {.model_id = 2, .entity = 1, .name = "cube"}};
  const std::uint64_t removed[] = {9};
  out.push_back(build_catalogue(3, entries, removed));
  const std::uint64_t hashes[] = {11, 12};
  out.push_back(build_mesh_request(hashes));
  out.push_back(build_ack(5));
  out.push_back(build_input({.sequence = 1, .client_time_us = 99, .ack_tick = 4}));
  out.push_back(build_command({.kind = vw::proto::CommandKind::Grab, .target = 3}));
  out.push_back(build_correction({.input_sequence = 1, .reason = "into a wall"}));
  out.push_back(build_error(vw::proto::ErrorCode::RateLimited, "too many inputs", false));
  out.push_back(build_ping({.client_time_us = 123}));
  out.push_back(build_pong({.client_time_us = 123, .server_time_us = 456, .server_tick = 7}));
  out.push_back(build_bye("done"));
  const auto kx = vwfuzz::fuzz_key();
  out.push_back(build_accept(kx));
  out.push_back(build_challenge(0x0123456789abcdefull));
  out.push_back(build_challenge_response(0x0123456789abcdefull));
  for (auto& p : snapshot_parts(false)) out.push_back(std::move(p));
  out.push_back(build_redirect("127.0.0.1:7702", "vwh1.00112233445566778899aabbccddeeff",
                               "crossed into region east"));
  return out;
}

// What a closed server sends a client (session_script.hpp): the plain Accept, then sealed by the
// driver (tag 3: TCP frames, tag 2: datagrams) Welcome, a Catalogue, the Meshes, snapshots, a
// Pong, an Error and Bye.
Bytes session_script(bool tcp_only) {
  WelcomeInfo w;
  w.client_id = 7;
  w.udp_port = tcp_only ? 0 : 28778;
  w.avatar_head = 10;
  const CatalogueEntryInfo entries[] = {
      {.model_id = 1,
       .entity = 0,
       .name = "floor",
       .kind = vw::proto::ModelKind::Stationary,
       .mesh_hash = 11},
      {.model_id = 2, .entity = 1, .name = "cube", .mesh_hash = 11},
      {.model_id = 10,
       .entity = 2,
       .name = "head",
       .kind = vw::proto::ModelKind::Kinematic,
       .mesh_hash = 11,
       .streamed_only = true}};
  const float verts[] = {0, 0, 0, 1, 0, 0, 0, 1, 0};
  const std::uint32_t idx[] = {0, 1, 2};
  const MeshDataInfo meshes[] = {{.hash = 11, .vertices = verts, .indices = idx}};
  Bytes out;
  append_record(out, 0, framed(build_accept({})));
  append_record(out, 3, build_welcome(w));
  append_record(out, 3, build_catalogue(1, entries));
  append_record(out, 3, build_meshes(meshes));
  for (const auto& p : snapshot_parts(false)) append_record(out, tcp_only ? 3 : 2, p);
  append_record(out, 2,
                build_pong({.client_time_us = 1'000'000, .server_time_us = 5, .server_tick = 3}));
  append_record(out, 3, build_error(vw::proto::ErrorCode::RateLimited, "slow down", false));
  append_record(out, 3,
                build_redirect("127.0.0.1:7702", "vwh1.00112233445566778899aabbccddeeff",
                               "crossed into region east"));
  append_record(out, 3, build_bye("server stopping"));
  return out;
}

void frames_and_envelopes() {
  const auto envs = sample_envelopes();
  Bytes stream{255};  // frame limit 16 + 255 * 64 bytes, chunks of 1 + 255 % 13
  for (std::size_t i = 0; i < envs.size(); ++i) {
    write("envelope", "msg" + std::to_string(i), envs[i]);
    const auto f = framed(envs[i]);
    stream.insert(stream.end(), f.begin(), f.end());
    Bytes one{255};
    one.insert(one.end(), f.begin(), f.end());
    write("frames", "one" + std::to_string(i), one);
  }
  write("frames", "stream", stream);
}

void datagrams() {
  const auto key = *SessionKey::from_bytes(vwfuzz::fuzz_key());
  const auto envs = sample_envelopes();
  for (std::size_t i = 0; i < envs.size(); ++i) {
    const auto dir = i % 2 ? Direction::ServerToClient : Direction::ClientToServer;
    auto d = seal(key, dir, 7, i, envs[i]);
    if (d) write("datagram", "sealed" + std::to_string(i), *d);
  }
}

void snapshots() {
  for (const bool exact : {false, true}) {
    Bytes script;
    for (const auto& p : snapshot_parts(exact)) append_record(script, exact ? 1 : 0, p);
    write("snapshot", exact ? "exact" : "quantised", script);
  }
  Bytes script;  // the first record's tag: bit 1, an as-of receiver (fuzz_snapshot.cpp)
  for (const auto& p : repeated_parts()) append_record(script, 2, p);
  write("snapshot", "as_of", script);
}

void pose_codec() {
  const PoseCodecConfig cfg;  // the default: 21 position bits, 13 rotation bits
  for (const bool exact : {false, true}) {
    PoseCodecConfig c = cfg;
    c.exact = exact;
    BitWriter w;
    QuantisedPose base = quantise(c, pose_at(0, 0));
    write_pose(w, c, base);
    for (std::uint32_t i = 1; i < 4; ++i) {
      const QuantisedPose q = quantise(c, pose_at(float(i), 0));
      w.write_bool(true);
      write_pose_delta(w, c, base, q);
      base = q;
    }
    Bytes in{static_cast<std::uint8_t>(c.position_bits - 1),
             static_cast<std::uint8_t>(c.rotation_bits - 4), static_cast<std::uint8_t>(exact)};
    in.insert(in.end(), w.bytes().begin(), w.bytes().end());
    write("pose_codec", exact ? "exact" : "default", in);
  }
}

void http_requests() {
  const char* requests[] = {"GET /metrics HTTP/1.1\r\nHost: 127.0.0.1:9100\r\nAccept: */*\r\n\r\n",
                            "GET /healthz HTTP/1.0\n\n",
                            "\r\nPOST /healthz?probe=1 HTTP/1.1\r\nUser-Agent: probe/1\r\n\r\n",
                            "GET /other HTTP/1.1\r\nX-Tab:\ta\tb\r\n\r\n"};
  int i = 0;
  for (const char* r : requests)
    write("http", "req" + std::to_string(i++), Bytes(r, r + std::strlen(r)));
}

void copy_files(const fs::path& data) {
  const auto copy = [&](const std::string& target, const fs::path& file) {
    fs::create_directories(g_out / target);
    fs::copy_file(file, g_out / target / file.filename(), fs::copy_options::overwrite_existing);
  };
  for (const auto& e : fs::recursive_directory_iterator(data)) {
    if (!e.is_regular_file()) continue;
    const auto ext = e.path().extension();
    if (ext == ".obj") copy("obj", e.path());
    if (ext == ".gltf") copy("gltf", e.path());
    if (ext == ".json") copy("world_file", e.path());
  }
}

// Connect tokens minted with the fuzz key (their text, and their private part as Hello carries
// it), and a stream of frames sealed with it.
void tokens_and_sealed_frames() {
  AuthKey key;
  const auto k = vwfuzz::fuzz_key();
  std::copy(k.begin(), k.end(), key.bytes.begin());
  const std::string users[] = {"alice", "bot-17"};
  for (const std::string& u : users) {
    auto t = mint_token(key, u, "127.0.0.1:7777", 1'800'000'000 - 30, 300);
    const std::string text = encode_token(*t), priv = private_text(*t);
    write("token", u + "_token", Bytes(text.begin(), text.end()));
    write("token", u + "_private", Bytes(priv.begin(), priv.end()));
  }
  FrameSealer out(*SessionKey::from_bytes(k), Direction::ClientToServer);
  Bytes stream;
  for (const auto& e : sample_envelopes()) {
    auto f = out.seal(e, kMaxClientFrameBytes);
    if (f) stream.insert(stream.end(), f->begin(), f->end());
  }
  write("channel", "sealed_stream", stream);
  write("channel", "envelope", sample_envelopes().front());
}

// The server slot's scripts (slot_script.hpp): a mode byte, then records whose tag is
// kind | source address << 3 | 4 ms steps << 5. A real Hello first, then sealed traffic.
std::uint8_t slot_tag(unsigned kind, unsigned from = 0, unsigned steps = 1) {
  return static_cast<std::uint8_t>(kind | from << 3 | steps << 5);
}

Bytes slot_input(std::uint32_t sequence, std::uint32_t ack) {
  InputInfo in;
  in.sequence = sequence;
  in.client_time_us = 1000u * sequence;
  in.head = pose_at(float(sequence), 0);
  in.ack_tick = ack;
  return build_input(in);
}

Bytes slot_script(std::uint8_t mode) {
  const std::string name = "seed";
  Bytes out{mode};
  append_record(out, slot_tag(7), Bytes(name.begin(), name.end()));
  append_record(out, slot_tag(1), build_ping({.client_time_us = 5}));
  append_record(out, slot_tag(3, 0), slot_input(1, 0));
  append_record(out, slot_tag(6, 0), {});
  append_record(out, slot_tag(5, 0, 4), build_pong({.client_time_us = 5, .server_tick = 3}));
  append_record(out, slot_tag(3, 0), build_ack(3));
  append_record(out, slot_tag(3, 0), build_ping({.client_time_us = 9}));
  append_record(out, slot_tag(3, 0), slot_input(2, 4));
  append_record(out, slot_tag(3, 0), slot_input(2, 4));     // stale
  append_record(out, slot_tag(3, 1, 2), slot_input(3, 4));  // another address: challenged
  append_record(out, slot_tag(6, 1), {});
  append_record(out, slot_tag(3, 2), build_challenge_response(12345));  // a wrong cookie
  append_record(out, slot_tag(1), build_command({.sequence = 1, .target = 2}));
  const std::uint64_t hashes[] = {0x1234, 0x5678};
  append_record(out, slot_tag(1), build_mesh_request(hashes));
  append_record(out, slot_tag(1), build_ack(6));
  append_record(out, slot_tag(3, 1), build_input({}));  // sequence 0: stale
  append_record(out, slot_tag(4), Bytes{3});
  append_record(out, slot_tag(5, 1), build_pong({.client_time_us = 6, .server_tick = 9}));
  append_record(out, slot_tag(1), build_bye("seed done"));
  append_record(out, slot_tag(5), build_bye("after close"));
  return out;
}

// Refusals: a second Hello (sealed), then traffic the closed slot must ignore; a Hello timeout.
Bytes slot_refusals(std::uint8_t mode) {
  const std::string name = "again";
  Bytes out{mode};
  append_record(out, slot_tag(7), Bytes(name.begin(), name.end()));
  append_record(out, slot_tag(3, 0), slot_input(1, 0));
  append_record(out, slot_tag(1), build_hello({.client_name = "twice"}));
  append_record(out, slot_tag(3, 0), slot_input(2, 0));
  append_record(out, slot_tag(5), build_ping({}));
  append_record(out, slot_tag(7), Bytes(name.begin(), name.end()));
  return out;
}

void server_slot() {
  for (std::uint8_t mode = 0; mode < 4; ++mode) {
    const std::string suffix =
        std::string(mode & 1 ? "token" : "open") + (mode & 2 ? "_tcp" : "_udp");
    write("slot", "script_" + suffix, slot_script(mode));
    write("slot", "refusals_" + suffix, slot_refusals(mode));
  }
  Bytes late{1};
  append_record(late, slot_tag(4), Bytes{255});  // no Hello within hello_timeout
  append_record(late, slot_tag(7), {});
  write("slot", "hello_timeout", late);
  Bytes idle{0};
  append_record(idle, slot_tag(7), {});
  append_record(idle, slot_tag(3, 3), slot_input(1, 0));
  append_record(idle, slot_tag(6, 3), {});
  append_record(idle, slot_tag(4), Bytes{250});  // nothing heard for the timeout
  write("slot", "idle_timeout", idle);
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 3) {
    std::fprintf(stderr,
                 "usage: fuzz_make_corpus OUT_DIR TEST_DATA_DIR (e.g. fuzz/corpus tests/data)\n");
    return 2;
  }
  g_out = argv[1];
  frames_and_envelopes();
  datagrams();
  snapshots();
  pose_codec();
  http_requests();
  tokens_and_sealed_frames();
  write("client_session", "udp", session_script(false));
  write("client_session", "tcp_only", session_script(true));
  server_slot();
  copy_files(argv[2]);
  std::printf("fuzz_make_corpus: wrote %s\n", g_out.c_str());
  return 0;
}
