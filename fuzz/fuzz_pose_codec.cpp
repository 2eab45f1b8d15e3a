// The pose codec (pose_codec.hpp): absolute and delta records from arbitrary bits with an
// arbitrary valid config must re-encode to themselves and dequantise to finite, unit poses
// (pose_script.hpp says how the input is laid out).
#include <cstdint>

#include "pose_script.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (!vwfuzz::pose_records_hold(data, size)) __builtin_trap();
  return 0;
}
