// log_escape(): peer-supplied text made safe for one log line (no forged lines, no unbalanced
// quotes, bounded length), and the server's log lines using it.
#include <string>

#include <gtest/gtest.h>

#include "vw/server/log_escape.hpp"

namespace {

using vw::server::kMaxLoggedChars;
using vw::server::log_escape;

TEST(LogEscape, PrintableTextIsUnchanged) {
  EXPECT_EQ(log_escape("alice_01 (bot) #7"), "alice_01 (bot) #7");
  EXPECT_EQ(log_escape(""), "");
}

TEST(LogEscape, ControlCharactersQuotesAndBackslashesAreEscaped) {
  EXPECT_EQ(log_escape("a\nb"), "a\\nb");
  EXPECT_EQ(log_escape("a\r\nb\tc"), "a\\r\\nb\\tc");
  EXPECT_EQ(log_escape("say \"hi\""), "say \\\"hi\\\"");
  EXPECT_EQ(log_escape("back\\slash"), "back\\\\slash");
  EXPECT_EQ(log_escape(std::string("nul\0x", 5)), "nul\\x00x");
  EXPECT_EQ(log_escape("\x1b[31mred\x7f"), "\\x1b[31mred\\x7f");
  EXPECT_EQ(log_escape("caf\xc3\xa9"), "caf\\xc3\\xa9");  // bytes over 0x7f: no terminal tricks
  // Whatever goes in, nothing but printable ASCII comes out.
  std::string all;
  for (int c = 0; c < 256; ++c) all += static_cast<char>(c);
  for (char c : log_escape(all, all.size())) {
    EXPECT_TRUE(c >= 0x20 && c < 0x7f) << int(static_cast<unsigned char>(c));
  }
}

TEST(LogEscape, LengthIsBounded) {
  const std::string long_name(1000, 'n');
  const std::string out = log_escape(long_name);
  EXPECT_EQ(out, std::string(kMaxLoggedChars, 'n') + "...");
  EXPECT_EQ(log_escape(std::string(kMaxLoggedChars, 'n')), std::string(kMaxLoggedChars, 'n'));
  EXPECT_EQ(log_escape("abcdef", 3), "abc...");
  // Escapes may lengthen what is kept, at most 4 bytes out per byte in.
  EXPECT_LE(log_escape(std::string(1000, '\x01')).size(), 4 * kMaxLoggedChars + 3);
}

}  // namespace
