#pragma once
// The server side of RFC 6455 WebSocket framing, pure: bytes in, bytes out, no sockets. A browser
// carries the TCP channel over it (docs/PROTOCOL.md, section 1a): each binary message holds
// exactly the bytes of one TCP frame (length prefix included), so everything above sees an
// ordinary TCP-only session.
//
//   auto accept = vw::net::websocket_accept(key);            // Sec-WebSocket-Accept for the 101
//   vw::net::WsReader ws(vw::net::kMaxClientFrameBytes + vw::net::kFrameHeaderBytes);
//   if (auto fed = ws.feed(chunk); !fed) { write(ws_close(fed.error().code, ...)); close(); }
//   while (auto event = ws.pop()) switch (event->kind) {
//     case WsEvent::Kind::Message: ...  // event->payload: one whole message, defragmented
//     case WsEvent::Kind::Ping: write(ws_frame(WsOpcode::Pong, event->payload)); ...
//     case WsEvent::Kind::Close: write(ws_close(event->close_code)); close(); ...
//   }
//   write(ws_frame(WsOpcode::Binary, tcp_frame));             // server frames are never masked

#include <array>
#include <cstddef>
#include <cstdint>
#include <deque>
#include <expected>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

namespace vw::net {

// The GUID of RFC 6455 section 1.3.
inline constexpr std::string_view kWebSocketGuid = "258EAFA5-E914-47DA-95CA-C5AB0DC85B11";
// The largest header a server frame needs: 2 bytes plus a 64-bit length.
inline constexpr std::size_t kWsMaxHeaderBytes = 10;
// Control frames carry at most 125 bytes (RFC 6455 5.5).
inline constexpr std::size_t kWsMaxControlPayload = 125;

enum class WsOpcode : std::uint8_t {
  Continuation = 0x0,
  Text = 0x1,
  Binary = 0x2,
  Close = 0x8,
  Ping = 0x9,
  Pong = 0xA,
};

// Close status codes (RFC 6455 7.4.1) this endpoint sends.
enum class WsClose : std::uint16_t {
  Normal = 1000,
  GoingAway = 1001,
  ProtocolError = 1002,
  UnsupportedData = 1003,  // a text message: the channel is binary
  NoStatus = 1005,         // received without a code; never sent
  InvalidPayload = 1007,
  PolicyViolation = 1008,
  TooBig = 1009,
};

struct WsError {
  WsClose code = WsClose::ProtocolError;
  std::string message;
};

struct WsEvent {
  enum class Kind : std::uint8_t { Message, Ping, Pong, Close };
  Kind kind = Kind::Message;
  std::vector<std::uint8_t> payload;       // Message: binary data; Ping/Pong: application data
  WsClose close_code = WsClose::NoStatus;  // Close: the peer's code (NoStatus when it gave none)
  std::string close_reason;                // Close: UTF-8, at most 123 bytes
};

// base64 (RFC 4648 section 4, with padding) of SHA-1(key + GUID): Sec-WebSocket-Accept.
std::string websocket_accept(std::string_view sec_websocket_key);
// SHA-1 (FIPS 180-4) of the bytes: only the handshake needs it, never for security.
std::array<std::uint8_t, 20> sha1(std::span<const std::uint8_t> bytes);
// A Sec-WebSocket-Key must be base64 of 16 bytes (RFC 6455 4.1): 24 characters, "==" at the end.
bool valid_websocket_key(std::string_view key);

// Reads what a client sends: frames must be masked (RFC 6455 5.1), reserved bits clear (no
// extension is negotiated), control frames unfragmented and at most 125 bytes, continuations
// only inside a fragmented message, messages binary (text is UnsupportedData) and at most
// max_message_bytes after reassembly (TooBig). Any violation is a sticky error: send
// ws_close(error.code) and close. After a Close frame nothing more is read.
class WsReader {
 public:
  explicit WsReader(std::size_t max_message_bytes) : max_message_(max_message_bytes) {}
  std::expected<void, WsError> feed(std::span<const std::uint8_t> bytes);
  // The next complete event, in order.
  std::optional<WsEvent> pop();
  bool closed() const { return closed_; }

 private:
  std::expected<void, WsError> parse();
  std::size_t max_message_;
  std::vector<std::uint8_t> buffer_;   // bytes not yet parsed (at most one partial frame)
  std::vector<std::uint8_t> message_;  // a fragmented message being reassembled
  bool in_message_ = false;
  bool closed_ = false;
  std::optional<WsError> error_;
  std::deque<WsEvent> events_;
};

// One unmasked, unfragmented server frame.
std::vector<std::uint8_t> ws_frame(WsOpcode opcode, std::span<const std::uint8_t> payload);
// The header alone (for a payload sent from its own buffer); returns the bytes used of `out`.
std::size_t ws_frame_header(WsOpcode opcode, std::size_t payload_bytes,
                            std::span<std::uint8_t, kWsMaxHeaderBytes> out);
// A Close frame with a status code and a reason (cut to 123 bytes).
std::vector<std::uint8_t> ws_close(WsClose code, std::string_view reason = {});

}  // namespace vw::net
