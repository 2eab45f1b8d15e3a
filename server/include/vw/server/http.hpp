#pragma once
// The HTTP/1.1 side of GET /metrics and GET /healthz, pure (no sockets): parsing a request head
// and building the whole response. The network layer (network.cpp) reads at most
// kMaxHeaderBytes, calls parse_request() as bytes arrive, writes respond()'s bytes and closes.

#include <cstddef>
#include <functional>
#include <optional>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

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
  std::string method, target, path;                          // path: the target without its query
  std::vector<std::pair<std::string, std::string>> headers;  // names as sent, values trimmed
  // The first header of that name (case-insensitive), or nullopt.
  std::optional<std::string_view> header(std::string_view name) const;
};

struct ParseResult {
  Parse status = Parse::Incomplete;
  Request request;
  std::size_t head_bytes = 0;  // Complete: bytes up to and including the blank line
};

// Looks at everything received so far (the request line, then header lines, then a blank line;
// CRLF or bare LF; leading blank lines are skipped).
ParseResult parse_request(std::string_view received);

// A file of the web client, served as it is (static_files.hpp loads them).
struct StaticFile {
  std::string content_type;
  std::string body;
};

struct Handlers {
  std::function<std::string()> metrics;  // the exposition text (render_metrics)
  std::function<bool()> healthy;         // world loaded, ports open, tick loop running
  // The web client's file for a path ("/" is "/index.html"), or nullptr: a 404.
  std::function<const StaticFile*(std::string_view path)> file;
  // GET /directory (regions, docs/OPERATIONS.md "Finding a region"): JSON, "" while unknown;
  // unset: no such path.
  std::function<std::string()> directory = {};
};

// The path of the WebSocket endpoint on the HTTP listener (docs/PROTOCOL.md, section 1a).
inline constexpr std::string_view kWebSocketPath = "/ws";

// A GET of kWebSocketPath asking to upgrade (Upgrade: websocket): the caller answers with
// websocket_handshake() instead of respond().
bool is_websocket_request(const Request& r);
// The 101 Switching Protocols response to a valid opening handshake (RFC 6455 4.2.1: GET,
// HTTP/1.1, Host, Upgrade: websocket, Connection: Upgrade, a 16-byte Sec-WebSocket-Key,
// Sec-WebSocket-Version: 13), with ok = true; otherwise a 400 (426 for another version) naming
// the header at fault, with ok = false.
struct Handshake {
  bool ok = false;
  std::string response;
};
Handshake websocket_handshake(const Request& r);

// The whole response (status line, headers with Content-Length and Connection: close, body) to
// a parsed request: 200 for GET /metrics and GET /healthz (503 when not healthy) and for the
// web client's files (Handlers::file), 404 for other paths, 405 for other methods, 400 and 431 for
// Bad and TooLarge.
std::string respond(const ParseResult& parsed, const Handlers& handlers);

// A response with this status and a text/plain body.
std::string response(int status, std::string_view content_type, std::string_view body,
                     std::string_view extra_headers = {});

}  // namespace vw::server::http
