// Typed builders (one finished Envelope each) and the semantic checks that follow verification.
#include <cmath>
#include <cstdio>
#include <string>

#include "vw/net/frames.hpp"

namespace vw::net {

namespace fb = flatbuffers;

// ---- Conversions ------------------------------------------------------------------------------

proto::Pose to_proto(const Pose& p) {
  return proto::Pose(proto::Quat(p.q.a, p.q.b, p.q.c, p.q.d), proto::Vec3(p.p.x, p.p.y, p.p.z));
}
Pose from_proto(const proto::Pose& p) {
  return Pose{Quat{p.q().a(), p.q().b(), p.q().c(), p.q().d()},
              Vec3{p.p().x(), p.p().y(), p.p().z()}};
}
proto::Vec3 to_proto(const Vec3& v) {
  return proto::Vec3(v.x, v.y, v.z);
}
Vec3 from_proto(const proto::Vec3& v) {
  return Vec3{v.x(), v.y(), v.z()};
}

// ---- Builders ---------------------------------------------------------------------------------

namespace {

template <class T>
std::vector<std::uint8_t> finish(fb::FlatBufferBuilder& fbb, proto::Message type, fb::Offset<T> m) {
  fbb.Finish(proto::CreateEnvelope(fbb, type, m.Union()), proto::EnvelopeIdentifier());
  return {fbb.GetBufferPointer(), fbb.GetBufferPointer() + fbb.GetSize()};
}

fb::Offset<fb::String> string_or_null(fb::FlatBufferBuilder& fbb, std::string_view s) {
  return s.empty() ? fb::Offset<fb::String>() : fbb.CreateString(s.data(), s.size());
}

}  // namespace

std::vector<std::uint8_t> build_hello(const HelloInfo& m) {
  fb::FlatBufferBuilder fbb(256);
  const auto name = string_or_null(fbb, m.client_name);
  const auto token = string_or_null(fbb, m.auth_token);
  const auto& d = m.display;
  const auto display = proto::CreateDisplay(fbb, d.width, d.height, d.fov_left, d.fov_right,
                                            d.fov_up, d.fov_down, d.ipd);
  const auto kx = m.key_exchange.empty()
                      ? fb::Offset<fb::Vector<std::uint8_t>>()
                      : fbb.CreateVector(m.key_exchange.data(), m.key_exchange.size());
  return finish(fbb, proto::Message::Hello,
                proto::CreateHello(fbb, m.protocol_version, name, display, token, m.tcp_only,
                                   m.exact_poses, kx));
}

std::vector<std::uint8_t> build_accept(std::span<const std::uint8_t> key_exchange) {
  fb::FlatBufferBuilder fbb(64);
  const auto kx = key_exchange.empty() ? fb::Offset<fb::Vector<std::uint8_t>>()
                                       : fbb.CreateVector(key_exchange.data(), key_exchange.size());
  return finish(fbb, proto::Message::Accept, proto::CreateAccept(fbb, kx));
}

std::vector<std::uint8_t> build_challenge(std::uint64_t cookie) {
  fb::FlatBufferBuilder fbb(32);
  return finish(fbb, proto::Message::Challenge, proto::CreateChallenge(fbb, cookie));
}

std::vector<std::uint8_t> build_challenge_response(std::uint64_t cookie) {
  fb::FlatBufferBuilder fbb(32);
  return finish(fbb, proto::Message::ChallengeResponse,
                proto::CreateChallengeResponse(fbb, cookie));
}

std::vector<std::uint8_t> build_welcome(const WelcomeInfo& m) {
  fb::FlatBufferBuilder fbb(256);
  const proto::Pose spawn = to_proto(m.spawn);
  const proto::Vec3 world_min = to_proto(m.codec.world_min);
  proto::WelcomeBuilder b(fbb);
  b.add_protocol_version(m.protocol_version);
  b.add_client_id(m.client_id);
  b.add_tick_rate(m.tick_rate);
  b.add_server_tick(m.server_tick);
  b.add_server_time_us(m.server_time_us);
  b.add_udp_port(m.udp_port);
  b.add_avatar_head(m.avatar_head);
  b.add_avatar_left_hand(m.avatar_left_hand);
  b.add_avatar_right_hand(m.avatar_right_hand);
  b.add_spawn(&spawn);
  b.add_position_step(m.codec.position_step);
  b.add_world_min(&world_min);
  b.add_rotation_bits(m.codec.rotation_bits);
  b.add_position_bits(m.codec.position_bits);
  b.add_exact_poses(m.codec.exact_poses);
  b.add_snapshot_as_of(m.snapshot_as_of);
  return finish(fbb, proto::Message::Welcome, b.Finish());
}

std::vector<std::uint8_t> build_catalogue(std::uint32_t tick,
                                          std::span<const CatalogueEntryInfo> entries,
                                          std::span<const std::uint64_t> removed) {
  fb::FlatBufferBuilder fbb(256 + 64 * entries.size());
  std::vector<fb::Offset<proto::CatalogueEntry>> offsets;
  offsets.reserve(entries.size());
  for (const auto& e : entries) {
    const auto name = string_or_null(fbb, e.name);
    const proto::Pose pose = to_proto(e.pose);
    offsets.push_back(proto::CreateCatalogueEntry(fbb, e.model_id, name, e.kind, e.mesh_hash,
                                                  e.color, &pose, e.entity, e.streamed_only));
  }
  const auto vec = fbb.CreateVector(offsets);
  const auto rem = fbb.CreateVector(removed.data(), removed.size());
  return finish(fbb, proto::Message::Catalogue, proto::CreateCatalogue(fbb, tick, vec, rem));
}

std::vector<std::uint8_t> build_mesh_request(std::span<const std::uint64_t> hashes) {
  fb::FlatBufferBuilder fbb(64 + 8 * hashes.size());
  const auto vec = fbb.CreateVector(hashes.data(), hashes.size());
  return finish(fbb, proto::Message::MeshRequest, proto::CreateMeshRequest(fbb, vec));
}

std::vector<std::uint8_t> build_meshes(std::span<const MeshDataInfo> meshes) {
  std::size_t guess = 64;
  for (const auto& m : meshes) guess += 32 + 4 * (m.vertices.size() + m.indices.size());
  fb::FlatBufferBuilder fbb(guess);
  std::vector<fb::Offset<proto::MeshData>> offsets;
  offsets.reserve(meshes.size());
  for (const auto& m : meshes) {
    const auto v = fbb.CreateVector(m.vertices.data(), m.vertices.size());
    const auto i = fbb.CreateVector(m.indices.data(), m.indices.size());
    offsets.push_back(proto::CreateMeshData(fbb, m.hash, v, i));
  }
  const auto vec = fbb.CreateVector(offsets);
  return finish(fbb, proto::Message::Meshes, proto::CreateMeshes(fbb, vec));
}

std::vector<std::uint8_t> build_snapshot(const SnapshotInfo& m) {
  fb::FlatBufferBuilder fbb(128 + m.data.size());
  const auto data = fbb.CreateVector(m.data.data(), m.data.size());
  fb::Offset<fb::Vector<std::uint32_t>> removed;
  if (!m.removed.empty()) removed = fbb.CreateVector(m.removed.data(), m.removed.size());
  fb::Offset<fb::Vector<std::uint32_t>> repeated;
  if (!m.repeated.empty()) repeated = fbb.CreateVector(m.repeated.data(), m.repeated.size());
  return finish(
      fbb, proto::Message::Snapshot,
      proto::CreateSnapshot(fbb, m.tick, m.baseline_tick, m.server_time_us, m.part, m.part_count,
                            m.body_count, data, removed, m.time_dilation, repeated));
}

std::size_t snapshot_envelope_bytes(std::size_t data_bytes, std::size_t removed,
                                    std::size_t repeated) {
  // Measured on the largest header (every field non-default); +8 covers alignment padding.
  static const std::size_t overhead = [] {
    const std::uint8_t one = 0;
    const auto bytes = build_snapshot({.tick = 0xffffffffu,
                                       .baseline_tick = 0xffffffffu,
                                       .server_time_us = ~std::uint64_t{0},
                                       .part = 0xffff,
                                       .part_count = 0xffff,
                                       .body_count = 0xffffffffu,
                                       .data = std::span<const std::uint8_t>(&one, 1),
                                       .time_dilation = 0.5f});
    return bytes.size() - 1;
  }();
  // A list (removed, repeated) adds its vector (length word + entries), a vtable slot and offset.
  const auto list = [](std::size_t n) { return n == 0 ? std::size_t{0} : 4 * n + 16; };
  return overhead + data_bytes + 8 + list(removed) + list(repeated);
}

std::vector<std::uint8_t> build_ack(std::uint32_t tick) {
  fb::FlatBufferBuilder fbb(64);
  return finish(fbb, proto::Message::Ack, proto::CreateAck(fbb, tick));
}

std::vector<std::uint8_t> build_input(const InputInfo& m) {
  fb::FlatBufferBuilder fbb(192);
  const proto::Pose head = to_proto(m.head), left = to_proto(m.left_hand),
                    right = to_proto(m.right_hand);
  return finish(
      fbb, proto::Message::Input,
      proto::CreateInput(fbb, m.sequence, m.client_time_us, &head, &left, &right, m.ack_tick));
}

std::vector<std::uint8_t> build_command(const CommandInfo& m) {
  fb::FlatBufferBuilder fbb(128);
  const proto::Vec3 impulse = to_proto(m.impulse), vel = to_proto(m.release_velocity);
  return finish(fbb, proto::Message::Command,
                proto::CreateCommand(fbb, m.sequence, m.kind, m.hand, m.target, &impulse, &vel));
}

std::vector<std::uint8_t> build_correction(const CorrectionInfo& m) {
  fb::FlatBufferBuilder fbb(256);
  const auto reason = string_or_null(fbb, m.reason);
  const proto::Pose head = to_proto(m.head), left = to_proto(m.left_hand),
                    right = to_proto(m.right_hand);
  return finish(fbb, proto::Message::Correction,
                proto::CreateCorrection(fbb, m.input_sequence, reason, &head, &left, &right));
}

std::vector<std::uint8_t> build_error(proto::ErrorCode code, std::string_view reason, bool fatal) {
  fb::FlatBufferBuilder fbb(128 + reason.size());
  const auto r = string_or_null(fbb, reason);
  return finish(fbb, proto::Message::Error, proto::CreateError(fbb, code, r, fatal));
}

std::vector<std::uint8_t> build_command_result(const CommandResultInfo& m) {
  fb::FlatBufferBuilder fbb(128 + m.reason.size());
  const auto r = string_or_null(fbb, m.reason);
  return finish(fbb, proto::Message::CommandResult,
                proto::CreateCommandResult(fbb, m.sequence, m.kind, m.code, m.target, r));
}

std::vector<std::uint8_t> build_ping(const PingInfo& m) {
  fb::FlatBufferBuilder fbb(64);
  return finish(fbb, proto::Message::Ping, proto::CreatePing(fbb, m.client_time_us));
}

std::vector<std::uint8_t> build_pong(const PongInfo& m) {
  fb::FlatBufferBuilder fbb(64);
  return finish(
      fbb, proto::Message::Pong,
      proto::CreatePong(fbb, m.client_time_us, m.server_time_us, m.server_tick, m.server_hold_us));
}

std::vector<std::uint8_t> build_bye(std::string_view reason) {
  fb::FlatBufferBuilder fbb(64 + reason.size());
  const auto r = string_or_null(fbb, reason);
  return finish(fbb, proto::Message::Bye, proto::CreateBye(fbb, r));
}

std::vector<std::uint8_t> build_redirect(std::string_view address, std::string_view token,
                                         std::string_view reason, std::string_view web_address) {
  fb::FlatBufferBuilder fbb(128 + address.size() + token.size() + reason.size() +
                            web_address.size());
  const auto a = string_or_null(fbb, address);
  const auto t = string_or_null(fbb, token);
  const auto r = string_or_null(fbb, reason);
  const auto w = string_or_null(fbb, web_address);
  return finish(fbb, proto::Message::Redirect, proto::CreateRedirect(fbb, a, t, r, w));
}

// ---- Checks -----------------------------------------------------------------------------------

namespace {

std::string num(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.6g", v);
  return buf;
}

bool finite(const proto::Vec3& v) {
  return std::isfinite(v.x()) && std::isfinite(v.y()) && std::isfinite(v.z());
}

Result<void> check_vec(const proto::Vec3* v, std::string_view what, bool required) {
  if (v == nullptr) {
    if (required) return fail(std::string(what) + " is missing");
    return {};
  }
  if (!finite(*v)) return fail(std::string(what) + " has a non-finite component");
  return {};
}

Result<void> check_string(const fb::String* s, std::string_view what, std::size_t max) {
  if (s != nullptr && s->size() > max) {
    return fail(std::string(what) + " has " + std::to_string(s->size()) +
                " bytes, more than the limit of " + std::to_string(max));
  }
  return {};
}

Result<void> check_pose_ptr(const proto::Pose* p, std::string_view what) {
  if (p == nullptr) return fail(std::string(what) + " is missing");
  return check_pose(*p, what);
}

template <class E>
bool in_enum(E e) {
  return static_cast<unsigned>(e) <= static_cast<unsigned>(E::MAX);
}

}  // namespace

Result<void> check_pose(const proto::Pose& pose, std::string_view what) {
  const auto& q = pose.q();
  if (!std::isfinite(q.a()) || !std::isfinite(q.b()) || !std::isfinite(q.c()) ||
      !std::isfinite(q.d())) {
    return fail(std::string(what) + ".q has a non-finite component");
  }
  const double n = std::sqrt(double(q.a()) * q.a() + double(q.b()) * q.b() + double(q.c()) * q.c() +
                             double(q.d()) * q.d());
  if (std::abs(n - 1.0) > 1e-3) {
    return fail(std::string(what) + ".q is not a unit quaternion (norm " + num(n) +
                "); normalise it before sending");
  }
  if (!finite(pose.p())) return fail(std::string(what) + ".p has a non-finite component");
  return {};
}

Result<void> check_hello(const proto::Hello& m) {
  if (m.protocol_version() != kProtocolVersion) {
    return fail("Hello.protocol_version is " + std::to_string(m.protocol_version()) +
                "; this server speaks major version " + std::to_string(kProtocolVersion));
  }
  if (auto r = check_string(m.client_name(), "Hello.client_name", kMaxNameBytes); !r) return r;
  if (auto r = check_string(m.auth_token(), "Hello.auth_token", kMaxTokenBytes); !r) return r;
  if (m.key_exchange() != nullptr && m.key_exchange()->size() != kKeyExchangeBytes) {
    return fail("Hello.key_exchange has " + std::to_string(m.key_exchange()->size()) +
                " bytes; an X25519 public key has 32");
  }
  if (const auto* d = m.display()) {
    const float f[] = {d->fov_left(), d->fov_right(), d->fov_up(), d->fov_down(), d->ipd()};
    for (float v : f) {
      if (!std::isfinite(v)) return fail("Hello.display has a non-finite field of view or ipd");
    }
    if (!(d->fov_left() < d->fov_right()) || !(d->fov_down() < d->fov_up())) {
      return fail("Hello.display: fov_left must be below fov_right and fov_down below fov_up");
    }
    if (d->fov_right() - d->fov_left() >= 2.0f * kPi || d->fov_up() - d->fov_down() >= kPi) {
      return fail("Hello.display: field of view wider than 2 pi (horizontal) or pi (vertical)");
    }
    if (d->ipd() < 0.0f || d->ipd() > 0.2f) {
      return fail("Hello.display.ipd is " + num(d->ipd()) + " m; expected 0 to 0.2");
    }
  }
  return {};
}

Result<void> check_welcome(const proto::Welcome& m) {
  if (m.protocol_version() != kProtocolVersion) {
    return fail("Welcome.protocol_version is " + std::to_string(m.protocol_version()) +
                "; this client speaks major version " + std::to_string(kProtocolVersion));
  }
  if (m.tick_rate() == 0) return fail("Welcome.tick_rate is 0");
  if (const auto* s = m.spawn()) {
    if (auto r = check_pose(*s, "Welcome.spawn"); !r) return r;
  }
  if (auto r = check_vec(m.world_min(), "Welcome.world_min", !m.exact_poses()); !r) return r;
  if (!m.exact_poses()) {
    if (!std::isfinite(m.position_step()) || !(m.position_step() > 0.0f)) {
      return fail("Welcome.position_step must be a positive number of metres");
    }
    if (m.position_bits() < 1 || m.position_bits() > 31) {
      return fail("Welcome.position_bits is " + std::to_string(m.position_bits()) +
                  "; expected 1 to 31");
    }
    if (m.rotation_bits() < 4 || m.rotation_bits() > 16) {
      return fail("Welcome.rotation_bits is " + std::to_string(m.rotation_bits()) +
                  "; expected 4 to 16");
    }
  }
  return {};
}

Result<void> check_catalogue(const proto::Catalogue& m) {
  if (const auto* es = m.entries()) {
    for (fb::uoffset_t i = 0; i < es->size(); ++i) {
      const auto* e = es->Get(i);
      const std::string what = "Catalogue.entries[" + std::to_string(i) + "]";
      if (e->model_id() == 0) return fail(what + ".model_id is 0 (the null id)");
      if (e->entity() >= kMaxEntities) {
        return fail(what + ".entity " + std::to_string(e->entity()) + " is past the limit of " +
                    std::to_string(kMaxEntities));
      }
      if (!in_enum(e->kind())) return fail(what + ".kind is not a ModelKind");
      if (auto r = check_string(e->name(), what + ".name", 256); !r) return r;
      if (auto r = check_pose_ptr(e->pose(), what + ".pose"); !r) return r;
    }
  }
  return {};
}

Result<void> check_mesh_request(const proto::MeshRequest& m) {
  if (m.hashes() == nullptr || m.hashes()->size() == 0) {
    return fail("MeshRequest.hashes is empty");
  }
  return {};
}

Result<void> check_meshes(const proto::Meshes& m) {
  if (const auto* ms = m.meshes()) {
    for (fb::uoffset_t i = 0; i < ms->size(); ++i) {
      const auto* mesh = ms->Get(i);
      const std::string what = "Meshes.meshes[" + std::to_string(i) + "]";
      const auto* v = mesh->vertices();
      const auto* idx = mesh->indices();
      const std::size_t nv = v ? v->size() : 0;
      const std::size_t ni = idx ? idx->size() : 0;
      if (nv % 3 != 0)
        return fail(what + ".vertices: count " + std::to_string(nv) + " is not x,y,z triples");
      if (ni % 3 != 0)
        return fail(what + ".indices: count " + std::to_string(ni) + " is not triangles");
      for (std::size_t k = 0; k < nv; ++k) {
        if (!std::isfinite(v->Get(static_cast<fb::uoffset_t>(k)))) {
          return fail(what + ".vertices[" + std::to_string(k) + "] is not finite");
        }
      }
      for (std::size_t k = 0; k < ni; ++k) {
        if (idx->Get(static_cast<fb::uoffset_t>(k)) >= nv / 3) {
          return fail(what + ".indices[" + std::to_string(k) +
                      "] = " + std::to_string(idx->Get(static_cast<fb::uoffset_t>(k))) +
                      " is past the last vertex (" + std::to_string(nv / 3) + " vertices)");
        }
      }
    }
  }
  return {};
}

Result<void> check_snapshot(const proto::Snapshot& m) {
  if (m.tick() == 0) return fail("Snapshot.tick is 0 (ticks start at 1)");
  if (m.baseline_tick() >= m.tick()) {
    return fail("Snapshot.baseline_tick " + std::to_string(m.baseline_tick()) +
                " is not before its tick " + std::to_string(m.tick()));
  }
  if (m.part_count() == 0) return fail("Snapshot.part_count is 0");
  if (m.part() >= m.part_count()) {
    return fail("Snapshot.part " + std::to_string(m.part()) + " is not below part_count " +
                std::to_string(m.part_count()));
  }
  const std::size_t data_bits = m.data() ? std::size_t{m.data()->size()} * 8 : 0;
  if (const auto* removed = m.removed(); removed != nullptr && removed->size() > 0) {
    if (m.part() != 0) return fail("Snapshot.removed is only allowed in part 0");
    for (flatbuffers::uoffset_t i = 1; i < removed->size(); ++i) {
      if (removed->Get(i) <= removed->Get(i - 1)) {
        return fail("Snapshot.removed is not strictly ascending at index " + std::to_string(i));
      }
    }
  }
  if (const auto* repeated = m.repeated(); repeated != nullptr && repeated->size() > 0) {
    if (repeated->size() > kMaxRepeatedPerPart) {
      return fail("Snapshot.repeated has " + std::to_string(repeated->size()) +
                  " entities; at most " + std::to_string(kMaxRepeatedPerPart) + " per part");
    }
    if (m.baseline_tick() == 0) {
      return fail("Snapshot.repeated in a full snapshot (baseline_tick 0): nothing to repeat");
    }
    for (flatbuffers::uoffset_t i = 1; i < repeated->size(); ++i) {
      if (repeated->Get(i) <= repeated->Get(i - 1)) {
        return fail("Snapshot.repeated is not strictly ascending at index " + std::to_string(i));
      }
    }
  }
  if (m.body_count() > data_bits) {
    return fail("Snapshot.body_count " + std::to_string(m.body_count()) + " exceeds what " +
                std::to_string(data_bits / 8) + " data bytes can hold");
  }
  return {};
}

Result<void> check_ack(const proto::Ack& m) {
  if (m.tick() == 0) return fail("Ack.tick is 0 (ticks start at 1)");
  return {};
}

Result<void> check_input(const proto::Input& m) {
  if (auto r = check_pose_ptr(m.head(), "Input.head"); !r) return r;
  if (auto r = check_pose_ptr(m.left_hand(), "Input.left_hand"); !r) return r;
  if (auto r = check_pose_ptr(m.right_hand(), "Input.right_hand"); !r) return r;
  return {};
}

Result<void> check_command(const proto::Command& m) {
  if (!in_enum(m.kind())) return fail("Command.kind is not a CommandKind");
  if (!in_enum(m.hand())) return fail("Command.hand is not a Hand");
  if (m.target() == 0 && m.kind() != proto::CommandKind::Release) {
    return fail("Command.target is 0 (the null id)");
  }
  if (auto r = check_vec(m.impulse(), "Command.impulse", m.kind() == proto::CommandKind::Push); !r)
    return r;
  if (auto r = check_vec(m.release_velocity(), "Command.release_velocity", false); !r) return r;
  return {};
}

Result<void> check_correction(const proto::Correction& m) {
  if (auto r = check_string(m.reason(), "Correction.reason", kMaxReasonBytes); !r) return r;
  if (auto r = check_pose_ptr(m.head(), "Correction.head"); !r) return r;
  if (auto r = check_pose_ptr(m.left_hand(), "Correction.left_hand"); !r) return r;
  if (auto r = check_pose_ptr(m.right_hand(), "Correction.right_hand"); !r) return r;
  return {};
}

Result<void> check_error(const proto::Error& m) {
  // An unknown code is accepted: codes are appended in minor revisions (treat as Internal).
  return check_string(m.reason(), "Error.reason", kMaxReasonBytes);
}

Result<void> check_ping(const proto::Ping&) {
  return {};
}
Result<void> check_pong(const proto::Pong&) {
  return {};
}
Result<void> check_bye(const proto::Bye& m) {
  return check_string(m.reason(), "Bye.reason", kMaxReasonBytes);
}
Result<void> check_redirect(const proto::Redirect& m) {
  if (m.address() == nullptr || m.address()->size() == 0)
    return fail("Redirect without an address");
  if (auto r = check_string(m.address(), "Redirect.address", kMaxAddressBytes); !r) return r;
  if (auto r = check_string(m.token(), "Redirect.token", kMaxRedirectTokenBytes); !r) return r;
  return check_string(m.reason(), "Redirect.reason", kMaxReasonBytes);
}
Result<void> check_accept(const proto::Accept& m) {
  if (m.key_exchange() != nullptr && m.key_exchange()->size() != kKeyExchangeBytes) {
    return fail("Accept.key_exchange has " + std::to_string(m.key_exchange()->size()) +
                " bytes; an X25519 public key has 32");
  }
  return {};
}

Result<void> check_command_result(const proto::CommandResult& m) {
  // An unknown code is accepted like an Error's (codes are appended: treat as Failed).
  return check_string(m.reason(), "CommandResult.reason", kMaxReasonBytes);
}

Result<void> check_envelope(const proto::Envelope& env) {
  using M = proto::Message;
  switch (env.message_type()) {
    case M::Hello:
      return check_hello(*env.message_as_Hello());
    case M::Welcome:
      return check_welcome(*env.message_as_Welcome());
    case M::Catalogue:
      return check_catalogue(*env.message_as_Catalogue());
    case M::MeshRequest:
      return check_mesh_request(*env.message_as_MeshRequest());
    case M::Meshes:
      return check_meshes(*env.message_as_Meshes());
    case M::Snapshot:
      return check_snapshot(*env.message_as_Snapshot());
    case M::Ack:
      return check_ack(*env.message_as_Ack());
    case M::Input:
      return check_input(*env.message_as_Input());
    case M::Command:
      return check_command(*env.message_as_Command());
    case M::Correction:
      return check_correction(*env.message_as_Correction());
    case M::Error:
      return check_error(*env.message_as_Error());
    case M::Ping:
      return check_ping(*env.message_as_Ping());
    case M::Pong:
      return check_pong(*env.message_as_Pong());
    case M::Bye:
      return check_bye(*env.message_as_Bye());
    case M::Accept:
      return check_accept(*env.message_as_Accept());
    case M::Challenge:
    case M::ChallengeResponse:
      return {};
    case M::Redirect:
      return check_redirect(*env.message_as_Redirect());
    case M::CommandResult:
      return check_command_result(*env.message_as_CommandResult());
    case M::NONE:
      return fail("envelope: carries no message");
  }
  return fail("envelope: unknown message type " + message_name(env.message_type()) +
              " (a newer peer; drop it)");
}

}  // namespace vw::net
