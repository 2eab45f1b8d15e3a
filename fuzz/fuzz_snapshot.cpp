// Snapshot deltas (snapshot.hpp): a sequence of Snapshot envelopes into one SnapshotReceiver
// (baselines, parts, removals, the pending window), and each part decoded on its own.
// Input: records (fuzz_input.hpp); the first record's tag picks the codec (bit 0: exact poses)
// and the receiver (bit 1: ReceiverConfig::as_of, which reads Snapshot.repeated).
#include <cstdint>
#include <utility>
#include <vector>

#include "fuzz_input.hpp"
#include "vw/net/snapshot.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace vw::net;
  vwfuzz::Records records({data, size});
  ReceiverConfig rc;
  rc.max_entities = 4096;
  rc.history_ticks = 16;
  bool first = true;
  std::vector<std::pair<std::uint32_t, QuantisedPose>> decoded;
  std::optional<SnapshotReceiver> receiver;
  while (auto rec = records.next()) {
    if (first) {
      rc.codec.exact = (rec->tag & 1) != 0;
      rc.as_of = (rec->tag & 2) != 0;
      receiver.emplace(rc);
      first = false;
    }
    // A copy, aligned as every receive path's buffer is (FlatBuffers reads scalars in place).
    const std::vector<std::uint8_t> envelope(rec->bytes.begin(), rec->bytes.end());
    const PartStatus status = receiver->apply_envelope(envelope);
    if (status == PartStatus::Completed && !receiver->latest_complete_tick()) __builtin_trap();
    auto env = open_message(envelope);
    if (!env || (*env)->message_type() != vw::proto::Message::Snapshot) continue;
    const auto& part = *(*env)->message_as_Snapshot();
    decoded.clear();
    const auto latest = receiver->latest_complete_tick();
    const TickState* baseline = latest ? receiver->state(*latest) : nullptr;
    if (decode_part(rc.codec, part, baseline, rc.max_entities, decoded)) {
      for (const auto& [entity, q] : decoded) {
        if (entity >= rc.max_entities) __builtin_trap();
        (void)q;
      }
    }
  }
  return 0;
}
