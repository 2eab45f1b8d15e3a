// RFC 6455 framing for the server side (websocket.hpp). Written here rather than taken from
// websocketpp (whose transport owns the sockets and callbacks, so it could not share the
// connection budgets of network.cpp) or Boost.Beast (Boost.Asio only, not our standalone Asio).
#include "vw/net/websocket.hpp"

#include <algorithm>
#include <bit>

namespace vw::net {
namespace {

constexpr std::string_view kBase64 =
    "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";

std::string base64(std::span<const std::uint8_t> in) {
  std::string out;
  out.reserve((in.size() + 2) / 3 * 4);
  for (std::size_t i = 0; i < in.size(); i += 3) {
    const std::uint32_t n = std::uint32_t{in[i]} << 16 |
                            (i + 1 < in.size() ? std::uint32_t{in[i + 1]} << 8 : 0u) |
                            (i + 2 < in.size() ? std::uint32_t{in[i + 2]} : 0u);
    out += kBase64[(n >> 18) & 63];
    out += kBase64[(n >> 12) & 63];
    out += i + 1 < in.size() ? kBase64[(n >> 6) & 63] : '=';
    out += i + 2 < in.size() ? kBase64[n & 63] : '=';
  }
  return out;
}

bool is_control(WsOpcode op) {
  return (static_cast<std::uint8_t>(op) & 0x8) != 0;
}

// UTF-8 as RFC 3629 allows it (no overlongs, no surrogates, at most U+10FFFF).
bool valid_utf8(std::span<const std::uint8_t> s) {
  for (std::size_t i = 0; i < s.size();) {
    const std::uint8_t c = s[i];
    std::size_t n = 0;
    std::uint32_t cp = 0;
    if (c < 0x80) {
      ++i;
      continue;
    } else if ((c & 0xE0) == 0xC0) {
      n = 1;
      cp = c & 0x1F;
    } else if ((c & 0xF0) == 0xE0) {
      n = 2;
      cp = c & 0x0F;
    } else if ((c & 0xF8) == 0xF0) {
      n = 3;
      cp = c & 0x07;
    } else {
      return false;
    }
    if (i + n >= s.size()) return false;
    for (std::size_t k = 1; k <= n; ++k) {
      if ((s[i + k] & 0xC0) != 0x80) return false;
      cp = cp << 6 | (s[i + k] & 0x3F);
    }
    constexpr std::uint32_t kMin[] = {0, 0x80, 0x800, 0x10000};
    if (cp < kMin[n] || cp > 0x10FFFF || (cp >= 0xD800 && cp <= 0xDFFF)) return false;
    i += n + 1;
  }
  return true;
}

// Close codes a peer may send (RFC 6455 7.4): 1000-1003, 1007-1011, 3000-4999.
bool valid_close_code(std::uint16_t code) {
  if (code >= 3000 && code <= 4999) return true;
  return (code >= 1000 && code <= 1003) || (code >= 1007 && code <= 1011);
}

}  // namespace

std::array<std::uint8_t, 20> sha1(std::span<const std::uint8_t> bytes) {
  std::uint32_t h[5] = {0x67452301, 0xEFCDAB89, 0x98BADCFE, 0x10325476, 0xC3D2E1F0};
  std::vector<std::uint8_t> m(bytes.begin(), bytes.end());
  const std::uint64_t bit_length = std::uint64_t{bytes.size()} * 8;
  m.push_back(0x80);
  while (m.size() % 64 != 56) m.push_back(0);
  for (int i = 7; i >= 0; --i) m.push_back(static_cast<std::uint8_t>(bit_length >> (8 * i)));
  for (std::size_t block = 0; block < m.size(); block += 64) {
    std::uint32_t w[80];
    for (int t = 0; t < 16; ++t) {
      const std::uint8_t* p = &m[block + 4 * static_cast<std::size_t>(t)];
      w[t] =
          std::uint32_t{p[0]} << 24 | std::uint32_t{p[1]} << 16 | std::uint32_t{p[2]} << 8 | p[3];
    }
    for (int t = 16; t < 80; ++t) w[t] = std::rotl(w[t - 3] ^ w[t - 8] ^ w[t - 14] ^ w[t - 16], 1);
    std::uint32_t a = h[0], b = h[1], c = h[2], d = h[3], e = h[4];
    for (int t = 0; t < 80; ++t) {
      std::uint32_t f = 0, k = 0;
      if (t < 20) {
        f = (b & c) | (~b & d);
        k = 0x5A827999;
      } else if (t < 40) {
        f = b ^ c ^ d;
        k = 0x6ED9EBA1;
      } else if (t < 60) {
        f = (b & c) | (b & d) | (c & d);
        k = 0x8F1BBCDC;
      } else {
        f = b ^ c ^ d;
        k = 0xCA62C1D6;
      }
      const std::uint32_t temp = std::rotl(a, 5) + f + e + k + w[t];
      e = d;
      d = c;
      c = std::rotl(b, 30);
      b = a;
      a = temp;
    }
    h[0] += a;
    h[1] += b;
    h[2] += c;
    h[3] += d;
    h[4] += e;
  }
  std::array<std::uint8_t, 20> out{};
  for (int i = 0; i < 20; ++i) out[i] = static_cast<std::uint8_t>(h[i / 4] >> (24 - 8 * (i % 4)));
  return out;
}

std::string websocket_accept(std::string_view key) {
  std::string joined(key);
  joined += kWebSocketGuid;
  const auto digest =
      sha1(std::span(reinterpret_cast<const std::uint8_t*>(joined.data()), joined.size()));
  return base64(digest);
}

bool valid_websocket_key(std::string_view key) {
  if (key.size() != 24 || !key.ends_with("==")) return false;
  return std::all_of(key.begin(), key.end() - 2,
                     [](char c) { return kBase64.find(c) != std::string_view::npos; });
}

std::expected<void, WsError> WsReader::feed(std::span<const std::uint8_t> bytes) {
  if (error_) return std::unexpected(*error_);
  if (closed_) return {};  // after Close nothing more is read (RFC 6455 5.5.1)
  buffer_.insert(buffer_.end(), bytes.begin(), bytes.end());
  if (auto r = parse(); !r) {
    error_ = r.error();
    buffer_.clear();
    message_.clear();
    return r;
  }
  return {};
}

std::optional<WsEvent> WsReader::pop() {
  if (events_.empty()) return std::nullopt;
  WsEvent e = std::move(events_.front());
  events_.pop_front();
  return e;
}

std::expected<void, WsError> WsReader::parse() {
  auto fail = [](WsClose code, std::string message) {
    return std::unexpected(WsError{code, "WebSocket: " + std::move(message)});
  };
  std::size_t pos = 0;
  while (!closed_) {
    const std::size_t avail = buffer_.size() - pos;
    if (avail < 2) break;
    const std::uint8_t b0 = buffer_[pos], b1 = buffer_[pos + 1];
    const bool fin = (b0 & 0x80) != 0;
    const auto op = static_cast<WsOpcode>(b0 & 0x0F);
    if ((b0 & 0x70) != 0) return fail(WsClose::ProtocolError, "reserved bits set (no extension)");
    switch (op) {
      case WsOpcode::Continuation:
      case WsOpcode::Text:
      case WsOpcode::Binary:
      case WsOpcode::Close:
      case WsOpcode::Ping:
      case WsOpcode::Pong:
        break;
      default:
        return fail(WsClose::ProtocolError,
                    "unknown opcode " + std::to_string(static_cast<int>(op)));
    }
    if ((b1 & 0x80) == 0) return fail(WsClose::ProtocolError, "a client frame is not masked");
    std::uint64_t length = b1 & 0x7F;
    std::size_t header = 2;
    if (length == 126) {
      header = 4;
      if (avail < header) break;
      length = std::uint64_t{buffer_[pos + 2]} << 8 | buffer_[pos + 3];
      if (length < 126) return fail(WsClose::ProtocolError, "length not in its shortest form");
    } else if (length == 127) {
      header = 10;
      if (avail < header) break;
      length = 0;
      for (int i = 0; i < 8; ++i) length = length << 8 | buffer_[pos + 2 + i];
      if (length >> 63) return fail(WsClose::ProtocolError, "64-bit length with its top bit set");
      if (length <= 0xFFFF) return fail(WsClose::ProtocolError, "length not in its shortest form");
    }
    if (is_control(op)) {
      if (!fin) return fail(WsClose::ProtocolError, "a fragmented control frame");
      if (length > kWsMaxControlPayload) {
        return fail(WsClose::ProtocolError, "a control frame over 125 bytes");
      }
    } else {
      const bool continuation = op == WsOpcode::Continuation;
      if (continuation != in_message_) {
        return fail(WsClose::ProtocolError, continuation ? "a continuation frame outside a message"
                                                         : "a new message inside a fragmented one");
      }
      if (op == WsOpcode::Text) {
        return fail(WsClose::UnsupportedData, "text message: this endpoint carries binary only");
      }
      if (length > max_message_ || message_.size() + length > max_message_) {
        return fail(WsClose::TooBig, "message over " + std::to_string(max_message_) + " bytes");
      }
    }
    header += 4;  // the masking key
    if (avail < header + length) break;
    std::array<std::uint8_t, 4> mask{};
    std::copy_n(buffer_.begin() + static_cast<std::ptrdiff_t>(pos + header - 4), 4, mask.begin());
    const auto begin = buffer_.begin() + static_cast<std::ptrdiff_t>(pos + header);
    std::vector<std::uint8_t> payload(begin, begin + static_cast<std::ptrdiff_t>(length));
    for (std::size_t i = 0; i < payload.size(); ++i) payload[i] ^= mask[i % 4];
    pos += header + static_cast<std::size_t>(length);
    switch (op) {
      case WsOpcode::Ping:
      case WsOpcode::Pong:
        events_.push_back({op == WsOpcode::Ping ? WsEvent::Kind::Ping : WsEvent::Kind::Pong,
                           std::move(payload),
                           WsClose::NoStatus,
                           {}});
        break;
      case WsOpcode::Close: {
        WsEvent e{WsEvent::Kind::Close, {}, WsClose::NoStatus, {}};
        if (payload.size() == 1) return fail(WsClose::ProtocolError, "a 1-byte close payload");
        if (payload.size() >= 2) {
          const auto code = static_cast<std::uint16_t>(payload[0] << 8 | payload[1]);
          if (!valid_close_code(code)) {
            return fail(WsClose::ProtocolError, "close code " + std::to_string(code));
          }
          const auto reason = std::span(payload).subspan(2);
          if (!valid_utf8(reason)) return fail(WsClose::InvalidPayload, "close reason not UTF-8");
          e.close_code = static_cast<WsClose>(code);
          e.close_reason.assign(reason.begin(), reason.end());
        }
        events_.push_back(std::move(e));
        closed_ = true;
        break;
      }
      default:
        message_.insert(message_.end(), payload.begin(), payload.end());
        in_message_ = !fin;
        if (fin) {
          events_.push_back({WsEvent::Kind::Message, std::move(message_), WsClose::NoStatus, {}});
          message_.clear();
        }
        break;
    }
  }
  buffer_.erase(buffer_.begin(), buffer_.begin() + static_cast<std::ptrdiff_t>(pos));
  if (closed_) buffer_.clear();
  return {};
}

std::size_t ws_frame_header(WsOpcode opcode, std::size_t n,
                            std::span<std::uint8_t, kWsMaxHeaderBytes> out) {
  out[0] = static_cast<std::uint8_t>(0x80 | static_cast<std::uint8_t>(opcode));
  if (n < 126) {
    out[1] = static_cast<std::uint8_t>(n);
    return 2;
  }
  if (n <= 0xFFFF) {
    out[1] = 126;
    out[2] = static_cast<std::uint8_t>(n >> 8);
    out[3] = static_cast<std::uint8_t>(n);
    return 4;
  }
  out[1] = 127;
  for (int i = 0; i < 8; ++i)
    out[2 + i] = static_cast<std::uint8_t>(std::uint64_t{n} >> (56 - 8 * i));
  return 10;
}

std::vector<std::uint8_t> ws_frame(WsOpcode opcode, std::span<const std::uint8_t> payload) {
  std::array<std::uint8_t, kWsMaxHeaderBytes> header{};
  const std::size_t h = ws_frame_header(opcode, payload.size(), header);
  std::vector<std::uint8_t> out(header.begin(), header.begin() + static_cast<std::ptrdiff_t>(h));
  out.insert(out.end(), payload.begin(), payload.end());
  return out;
}

std::vector<std::uint8_t> ws_close(WsClose code, std::string_view reason) {
  std::vector<std::uint8_t> payload{
      static_cast<std::uint8_t>(static_cast<std::uint16_t>(code) >> 8),
      static_cast<std::uint8_t>(static_cast<std::uint16_t>(code))};
  std::string_view cut = reason.substr(0, kWsMaxControlPayload - 2);
  // Never cut inside a UTF-8 sequence (an invalid reason is dropped whole).
  auto bytes = [](std::string_view v) {
    return std::span(reinterpret_cast<const std::uint8_t*>(v.data()), v.size());
  };
  while (!cut.empty() && !valid_utf8(bytes(cut))) cut.remove_suffix(1);
  payload.insert(payload.end(), cut.begin(), cut.end());
  return ws_frame(WsOpcode::Close, payload);
}

}  // namespace vw::net
