#pragma once
// The HTTP/1.1 side of GET /metrics and GET /healthz, pure (no sockets): parsing a request head
// and building the whole response. The network layer (network.cpp) reads at most
// kMaxHeaderBytes, calls parse_request() as bytes arrive, writes respond()'s bytes and closes.

#include <cstddef>
#include <functional>
#include <string>
#include <string_view>

namespace vw::server::http {

inline constexpr std::size_t kMaxHeaderBytes = 8 * 1024;  // request line and headers
inline constexpr double kHeaderTimeoutSeconds = 2.0;      // from accept to the request's blank line
inline constexpr double kTimeoutSeconds = 5.0;            // from accept to the response written
// At once. A newcomer over it closes an answered connection waiting for the peer's FIN, or else
// the one that has waited longest for its request head (slowloris, idle and unclosed connections
// cannot keep a probe out); only when every one is being answered is the newcomer closed.
inline constexpr std::size_t kMaxConnections = 256;

enum class Parse {
  Incomplete,  // no blank line yet: read more
  Complete,
  Bad,       // 400
  TooLarge,  // 431: no blank line within kMaxHeaderBytes
};

struct Request {
  std::string method, target, path;  // path: the target without its query
};

struct ParseResult {
  Parse status = Parse::Incomplete;
  Request request;
};

// Looks at everything received so far (the request line, then header lines, then a blank line;
// CRLF or bare LF; leading blank lines are skipped).
ParseResult parse_request(std::string_view received);

struct Handlers {
  std::function<std::string()> metrics;  // the exposition text (render_metrics)
  std::function<bool()> healthy;         // world loaded, ports open, tick loop running
};

// The whole response (status line, headers with Content-Length and Connection: close, body) to
// a parsed request: 200 for GET /metrics and GET /healthz (503 when not healthy), 404 for other
// paths, 405 for other methods, 400 and 431 for Bad and TooLarge.
std::string respond(const ParseResult& parsed, const Handlers& handlers);

// A response with this status and a text/plain body.
std::string response(int status, std::string_view content_type, std::string_view body,
                     std::string_view extra_headers = {});

}  // namespace vw::server::http
