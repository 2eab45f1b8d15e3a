// The server's per-client slot (net/slot.hpp), driven by slot_script.hpp: frames and datagrams
// from four addresses over time, after a real handshake (token or X25519), with the slot's
// invariants checked on every record (nothing after close, the amplification credit, counters).
#include <cstdint>

#include "slot_script.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  (void)vwfuzz::run_slot_script({data, size});
  return 0;
}
