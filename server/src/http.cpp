// HTTP/1.1 request parsing and responses for /metrics and /healthz. Pure: no Asio here (the
// listener is in network.cpp).
#include "vw/server/http.hpp"

#include <algorithm>

#include "vw/net/websocket.hpp"
#include "vw/server/metrics.hpp"

namespace vw::server::http {
namespace {

bool is_tchar(char c) {  // RFC 9110 token characters
  if ((c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9')) return true;
  switch (c) {
    case '!':
    case '#':
    case '$':
    case '%':
    case '&':
    case '\'':
    case '*':
    case '+':
    case '-':
    case '.':
    case '^':
    case '_':
    case '`':
    case '|':
    case '~':
      return true;
    default:
      return false;
  }
}

bool is_token(std::string_view s) {
  if (s.empty()) return false;
  for (char c : s) {
    if (!is_tchar(c)) return false;
  }
  return true;
}

// Visible ASCII, no spaces: a request target.
bool is_target(std::string_view s) {
  if (s.empty() || s.front() != '/') return false;
  for (char c : s) {
    if (c <= 0x20 || c >= 0x7f) return false;
  }
  return true;
}

// A header field value: visible characters, spaces, tabs and obs-text; no control characters.
bool is_field_value(std::string_view s) {
  for (char c : s) {
    const auto u = static_cast<unsigned char>(c);
    if ((u < 0x20 && c != '\t') || u == 0x7f) return false;
  }
  return true;
}

const char* reason_phrase(int status) {
  switch (status) {
    case 200:
      return "OK";
    case 400:
      return "Bad Request";
    case 101:
      return "Switching Protocols";
    case 404:
      return "Not Found";
    case 405:
      return "Method Not Allowed";
    case 426:
      return "Upgrade Required";
    case 431:
      return "Request Header Fields Too Large";
    case 500:
      return "Internal Server Error";
    case 503:
      return "Service Unavailable";
    default:
      return "Unknown";
  }
}

bool parse_request_line(std::string_view line, Request& r) {
  const auto sp1 = line.find(' ');
  if (sp1 == std::string_view::npos) return false;
  const auto sp2 = line.find(' ', sp1 + 1);
  if (sp2 == std::string_view::npos || line.find(' ', sp2 + 1) != std::string_view::npos) {
    return false;
  }
  const auto method = line.substr(0, sp1);
  const auto target = line.substr(sp1 + 1, sp2 - sp1 - 1);
  const auto version = line.substr(sp2 + 1);
  if (!is_token(method) || !is_target(target)) return false;
  if (version != "HTTP/1.1" && version != "HTTP/1.0") return false;
  r.method = method;
  r.target = target;
  r.path = target.substr(0, target.find_first_of("?#"));
  return true;
}

std::string_view trim(std::string_view s) {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t')) s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\t')) s.remove_suffix(1);
  return s;
}

bool iequals(std::string_view a, std::string_view b) {
  auto lower = [](char c) { return c >= 'A' && c <= 'Z' ? static_cast<char>(c + 32) : c; };
  return a.size() == b.size() && std::equal(a.begin(), a.end(), b.begin(),
                                            [&](char x, char y) { return lower(x) == lower(y); });
}

// A comma-separated header value holds this token (case-insensitive), e.g. Connection: Upgrade.
bool has_token(std::string_view value, std::string_view token) {
  while (!value.empty()) {
    const auto comma = value.find(',');
    if (iequals(trim(value.substr(0, comma)), token)) return true;
    if (comma == std::string_view::npos) break;
    value.remove_prefix(comma + 1);
  }
  return false;
}

bool parse_header_line(std::string_view line, Request& r) {
  const auto colon = line.find(':');
  if (colon == std::string_view::npos) return false;
  if (!is_token(line.substr(0, colon)) || !is_field_value(line.substr(colon + 1))) return false;
  r.headers.emplace_back(line.substr(0, colon), trim(line.substr(colon + 1)));
  return true;
}

}  // namespace

ParseResult parse_request(std::string_view received) {
  ParseResult out;
  std::size_t pos = 0;
  // Skip leading blank lines (RFC 9112 2.2).
  for (;;) {
    if (received.substr(pos).starts_with("\r\n")) {
      pos += 2;
    } else if (received.substr(pos).starts_with("\n")) {
      pos += 1;
    } else {
      break;
    }
  }
  bool first = true;
  for (;;) {
    const auto nl = received.find('\n', pos);
    if (nl == std::string_view::npos) {
      out.status = received.size() > kMaxHeaderBytes ? Parse::TooLarge : Parse::Incomplete;
      return out;
    }
    if (nl + 1 > kMaxHeaderBytes) {
      out.status = Parse::TooLarge;
      return out;
    }
    std::string_view line = received.substr(pos, nl - pos);
    if (line.ends_with('\r')) line.remove_suffix(1);
    pos = nl + 1;
    if (line.find('\r') != std::string_view::npos || line.find('\0') != std::string_view::npos) {
      out.status = Parse::Bad;
      return out;
    }
    if (first) {
      if (!parse_request_line(line, out.request)) {
        out.status = Parse::Bad;
        return out;
      }
      first = false;
      continue;
    }
    if (line.empty()) {
      out.status = Parse::Complete;
      out.head_bytes = pos;
      return out;
    }
    if (!parse_header_line(line, out.request)) {
      out.status = Parse::Bad;
      return out;
    }
  }
}

std::string response(int status, std::string_view content_type, std::string_view body,
                     std::string_view extra_headers) {
  std::string r = "HTTP/1.1 " + std::to_string(status) + " " + reason_phrase(status) + "\r\n";
  r += "Content-Type: ";
  r += content_type;
  r += "\r\nContent-Length: " + std::to_string(body.size()) + "\r\n";
  r += extra_headers;
  r += "Connection: close\r\n\r\n";
  r += body;
  return r;
}

std::string respond(const ParseResult& parsed, const Handlers& handlers) {
  constexpr std::string_view kText = "text/plain; charset=utf-8";
  switch (parsed.status) {
    case Parse::Incomplete:
    case Parse::Bad:
      return response(400, kText, "bad request\n");
    case Parse::TooLarge:
      return response(431, kText, "request header fields too large\n");
    case Parse::Complete:
      break;
  }
  const Request& r = parsed.request;
  const StaticFile* file = handlers.file ? handlers.file(r.path) : nullptr;
  const bool directory = r.path == "/directory" && handlers.directory;
  const bool known = r.path == "/metrics" || r.path == "/healthz" || file || directory;
  if (!known) return response(404, kText, "not found\n");
  if (r.method != "GET") return response(405, kText, "method not allowed\n", "Allow: GET\r\n");
  if (file) return response(200, file->content_type, file->body, "Cache-Control: no-cache\r\n");
  if (r.path == "/healthz") {
    const bool ok = handlers.healthy && handlers.healthy();
    return ok ? response(200, kText, "ok\n") : response(503, kText, "unavailable\n");
  }
  if (directory) {
    const std::string json = handlers.directory();
    return json.empty() ? response(503, kText, "the directory is not read yet\n")
                        : response(200, "application/json", json,
                                   // Any region's page may ask (it lost its own server).
                                   "Cache-Control: no-cache\r\nAccess-Control-Allow-Origin: *\r\n");
  }
  if (!handlers.metrics) return response(503, kText, "unavailable\n");
  return response(200, kMetricsContentType, handlers.metrics());
}

std::optional<std::string_view> Request::header(std::string_view name) const {
  for (const auto& [n, v] : headers) {
    if (iequals(n, name)) return std::string_view(v);
  }
  return std::nullopt;
}

bool is_websocket_request(const Request& r) {
  const auto upgrade = r.header("Upgrade");
  return r.path == kWebSocketPath && upgrade && has_token(*upgrade, "websocket");
}

Handshake websocket_handshake(const Request& r) {
  constexpr std::string_view kText = "text/plain; charset=utf-8";
  auto refuse = [&](std::string why) {
    return Handshake{false, response(400, kText, "WebSocket handshake: " + why + "\n")};
  };
  if (r.method != "GET") return refuse("the method must be GET");
  if (!r.header("Host")) return refuse("no Host header");
  const auto connection = r.header("Connection");
  if (!connection || !has_token(*connection, "upgrade")) {
    return refuse("Connection must include Upgrade");
  }
  const auto version = r.header("Sec-WebSocket-Version");
  if (!version || trim(*version) != "13") {
    return Handshake{false,
                     response(426, kText, "WebSocket handshake: Sec-WebSocket-Version must be 13\n",
                              "Sec-WebSocket-Version: 13\r\n")};
  }
  const auto key = r.header("Sec-WebSocket-Key");
  if (!key || !net::valid_websocket_key(*key)) {
    return refuse("Sec-WebSocket-Key must be base64 of 16 bytes");
  }
  std::string out =
      "HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\n"
      "Connection: Upgrade\r\nSec-WebSocket-Accept: ";
  out += net::websocket_accept(*key);
  out += "\r\n\r\n";
  return Handshake{true, std::move(out)};
}

}  // namespace vw::server::http
