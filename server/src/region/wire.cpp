#include "vw/server/region/wire.hpp"

#include <flatbuffers/flatbuffers.h>

#include "vw/schema/region_generated.h"

namespace vw::server::region {
namespace {

namespace fb = vw::region;

fb::Body to_wire(std::uint32_t model, const BodyState& s) {
  const Quat& q = s.pose.q;
  return {model,
          fb::Quat(q.a, q.b, q.c, q.d),
          fb::Vec3(s.pose.p.x, s.pose.p.y, s.pose.p.z),
          fb::Vec3(s.linear.x, s.linear.y, s.linear.z),
          fb::Vec3(s.angular.x, s.angular.y, s.angular.z),
          s.sleeping};
}

Vec3 from_wire(const fb::Vec3& v) {
  return {v.x(), v.y(), v.z()};
}

BodyState from_wire(const fb::Body& b) {
  BodyState s;
  s.pose.q = Quat{b.q().a(), b.q().b(), b.q().c(), b.q().d()};
  s.pose.p = from_wire(b.p());
  s.linear = from_wire(b.linear());
  s.angular = from_wire(b.angular());
  s.sleeping = b.sleeping();
  return s;
}

fb::Pose to_wire(const Pose& p) {
  return {fb::Quat(p.q.a, p.q.b, p.q.c, p.q.d), fb::Vec3(p.p.x, p.p.y, p.p.z)};
}

Pose from_wire(const fb::Pose* p) {
  if (p == nullptr) return Pose{Quat{0, 0, 0, 0}, Vec3(0)};  // not unit: refused by the check
  return Pose{Quat{p->q().a(), p->q().b(), p->q().c(), p->q().d()}, from_wire(p->p())};
}

std::string text(const flatbuffers::String* s) {
  return s == nullptr ? std::string() : s->str();
}

std::vector<std::uint8_t> finish(flatbuffers::FlatBufferBuilder& fbb, fb::Message type,
                                 flatbuffers::Offset<void> message) {
  fbb.Finish(fb::CreateBusEnvelope(fbb, type, message));
  return {fbb.GetBufferPointer(), fbb.GetBufferPointer() + fbb.GetSize()};
}

}  // namespace

std::vector<std::uint8_t> encode(const HandoffMessage& m) {
  flatbuffers::FlatBufferBuilder fbb(256);
  const fb::Body body = to_wire(m.model, m.state);
  const auto reason = m.reason.empty() ? 0 : fbb.CreateString(m.reason);
  const auto h = fb::CreateHandoff(fbb, static_cast<fb::HandoffKind>(m.kind), m.id, m.from, m.to,
                                   &body, reason);
  return finish(fbb, fb::Message::Handoff, h.Union());
}

std::vector<std::uint8_t> encode(const GhostBatch& g) {
  flatbuffers::FlatBufferBuilder fbb(64 + 64 * g.bodies.size());
  std::vector<fb::Body> bodies;
  bodies.reserve(g.bodies.size());
  for (const auto& [model, state] : g.bodies) bodies.push_back(to_wire(model, state));
  const auto v = fbb.CreateVectorOfStructs(bodies);
  return finish(fbb, fb::Message::Ghosts, fb::CreateGhosts(fbb, g.from, g.tick, v).Union());
}

std::vector<std::uint8_t> encode(const AvatarRequest& m) {
  flatbuffers::FlatBufferBuilder fbb(256);
  const auto user = fbb.CreateString(m.user);
  const fb::Pose head = to_wire(m.head), left = to_wire(m.left), right = to_wire(m.right);
  const auto r =
      fb::CreateAvatarRequest(fbb, m.id, m.from, m.to, m.client_id, user, &head, &left, &right);
  return finish(fbb, fb::Message::AvatarRequest, r.Union());
}

std::vector<std::uint8_t> encode(const AvatarTicket& m) {
  flatbuffers::FlatBufferBuilder fbb(512);
  const auto address = fbb.CreateString(m.address);
  const auto token = fbb.CreateString(m.token);
  const auto refused = m.refused.empty() ? 0 : fbb.CreateString(m.refused);
  const auto web = m.web_address.empty() ? 0 : fbb.CreateString(m.web_address);
  const auto t =
      fb::CreateAvatarTicket(fbb, m.id, m.from, m.to, m.client_id, address, token, refused, web);
  return finish(fbb, fb::Message::AvatarTicket, t.Union());
}

std::vector<std::uint8_t> encode(const OwnersQuery& m) {
  flatbuffers::FlatBufferBuilder fbb(128);
  const auto reply = m.reply.empty() ? 0 : fbb.CreateString(m.reply);
  return finish(fbb, fb::Message::OwnersQuery,
                fb::CreateOwnersQuery(fbb, m.id, m.from, m.to, reply).Union());
}

std::vector<std::uint8_t> encode(const OwnersAnswer& m) {
  flatbuffers::FlatBufferBuilder fbb(64 + 4 * (m.owned.size() + m.believed_yours.size()));
  const auto owned = fbb.CreateVector(m.owned);
  const auto yours = fbb.CreateVector(m.believed_yours);
  return finish(fbb, fb::Message::OwnersAnswer,
                fb::CreateOwnersAnswer(fbb, m.id, m.from, m.to, owned, yours).Union());
}

Result<BusPayload> decode(std::span<const std::uint8_t> bytes) {
  if (bytes.size() > kMaxBusMessage) {
    return fail("bus message of " + std::to_string(bytes.size()) + " bytes (at most " +
                std::to_string(kMaxBusMessage) + ")");
  }
  flatbuffers::Verifier verifier(bytes.data(), bytes.size(), 16, 1000);
  if (!fb::VerifyBusEnvelopeBuffer(verifier)) {
    return fail("bus message of " + std::to_string(bytes.size()) +
                " bytes: the FlatBuffers Verifier refused it (truncated or corrupt)");
  }
  const fb::BusEnvelope* e = fb::GetBusEnvelope(bytes.data());
  if (const fb::Handoff* h = e->message_as_Handoff()) {
    if (h->body() == nullptr) return fail("handoff message without its body");
    if (h->kind() > fb::HandoffKind::MAX) return fail("handoff message of an unknown kind");
    HandoffMessage m;
    m.kind = static_cast<HandoffKind>(h->kind());
    m.id = h->id();
    m.from = h->from();
    m.to = h->to();
    m.model = h->body()->model();
    m.state = from_wire(*h->body());
    if (h->reason() != nullptr) m.reason = h->reason()->str();
    return m;
  }
  if (const fb::Ghosts* g = e->message_as_Ghosts()) {
    GhostBatch out;
    out.from = g->from();
    out.tick = g->tick();
    if (g->bodies() != nullptr) {
      for (const fb::Body* b : *g->bodies()) out.bodies.emplace_back(b->model(), from_wire(*b));
    }
    return out;
  }
  if (const fb::AvatarRequest* r = e->message_as_AvatarRequest()) {
    return AvatarRequest{r->id(),
                         r->from(),
                         r->to(),
                         r->client_id(),
                         text(r->user()),
                         from_wire(r->head()),
                         from_wire(r->left_hand()),
                         from_wire(r->right_hand())};
  }
  if (const fb::AvatarTicket* t = e->message_as_AvatarTicket()) {
    return AvatarTicket{t->id(),
                        t->from(),
                        t->to(),
                        t->client_id(),
                        text(t->address()),
                        text(t->token()),
                        text(t->refused()),
                        text(t->web_address())};
  }
  if (const fb::OwnersQuery* q = e->message_as_OwnersQuery()) {
    return OwnersQuery{q->id(), q->from(), q->to(), text(q->reply())};
  }
  if (const fb::OwnersAnswer* a = e->message_as_OwnersAnswer()) {
    auto list = [](const flatbuffers::Vector<std::uint32_t>* v) {
      return v == nullptr ? std::vector<std::uint32_t>{}
                          : std::vector<std::uint32_t>(v->begin(), v->end());
    };
    return OwnersAnswer{a->id(), a->from(), a->to(), list(a->owned()), list(a->believed_yours())};
  }
  return fail("bus message of no known type");
}

std::string handoff_subject(const std::string& region) {
  return "vw.region." + region + ".handoff";
}

std::string ghost_subject(const std::string& region) {
  return "vw.region." + region + ".ghosts";
}

}  // namespace vw::server::region
