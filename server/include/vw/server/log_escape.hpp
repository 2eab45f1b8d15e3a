#pragma once
// Peer-supplied text (client names, Bye and Error reasons, HTTP bytes) on its way into a log
// line: a newline in a client name must not forge a second line, a quote must not end a quoted
// field, and a long name must not flood the log.

#include <algorithm>
#include <cstddef>
#include <string>
#include <string_view>

namespace vw::server {

inline constexpr std::size_t kMaxLoggedChars = 64;    // a name: input bytes kept, then "..."
inline constexpr std::size_t kMaxLoggedReason = 256;  // a reason (server text around peer text)

// Printable ASCII as it is; backslash and double quote backslash-escaped; \n \r \t by name;
// every other byte (control characters, DEL, bytes of UTF-8 sequences) as \xHH. At most
// max_chars input bytes are shown, then "..." says something was cut.
inline std::string log_escape(std::string_view s, std::size_t max_chars = kMaxLoggedChars) {
  static constexpr char kHex[] = "0123456789abcdef";
  std::string out;
  out.reserve(std::min(s.size(), max_chars) + 8);
  for (std::size_t i = 0; i < s.size() && i < max_chars; ++i) {
    const auto c = static_cast<unsigned char>(s[i]);
    switch (c) {
      case '\\':
        out += "\\\\";
        break;
      case '"':
        out += "\\\"";
        break;
      case '\n':
        out += "\\n";
        break;
      case '\r':
        out += "\\r";
        break;
      case '\t':
        out += "\\t";
        break;
      default:
        if (c >= 0x20 && c < 0x7f) {
          out += static_cast<char>(c);
        } else {
          out += "\\x";
          out += kHex[c >> 4];
          out += kHex[c & 0xf];
        }
    }
  }
  if (s.size() > max_chars) out += "...";
  return out;
}

}  // namespace vw::server
