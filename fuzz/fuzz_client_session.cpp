// The client's receive path (session.hpp): ClientSession is a pure object of bytes and time,
// driven by session_script.hpp (TCP bytes, raw datagrams, envelopes sealed as the server would).
#include <cstdint>

#include "session_script.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  (void)vwfuzz::run_session_script({data, size});
  return 0;
}
