// The HTTP request parser of /metrics and /healthz (server/src/http.cpp, pure): any bytes give
// a verdict, a complete request has a path that starts its target, and every verdict has a
// well-formed response.
#include <cstdint>
#include <string>
#include <string_view>

#include "vw/server/http.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  namespace http = vw::server::http;
  const std::string_view received(reinterpret_cast<const char*>(data), size);
  const http::ParseResult parsed = http::parse_request(received);
  if (parsed.status == http::Parse::Complete) {
    const auto& r = parsed.request;
    if (r.path.empty() || r.path.front() != '/' || !r.target.starts_with(r.path)) __builtin_trap();
    if (r.method.empty()) __builtin_trap();
  }
  if (received.size() > http::kMaxHeaderBytes && parsed.status == http::Parse::Incomplete) {
    __builtin_trap();  // a slow client may never hold more than the limit unanswered
  }
  const http::Handlers handlers{[] { return std::string("vw_up 1\n"); }, [] { return true; }, {}};
  const std::string response = http::respond(parsed, handlers);
  if (!response.starts_with("HTTP/1.1 ") || response.find("\r\n\r\n") == std::string::npos) {
    __builtin_trap();
  }
  return 0;
}
