// TCP framing and envelope opening (the FlatBuffers Verifier with explicit limits).
#include "vw/net/frames.hpp"

#include <cstring>
#include <string>

namespace vw::net {

namespace {

void put_u32_le(std::uint8_t* out, std::uint32_t v) {
  out[0] = static_cast<std::uint8_t>(v);
  out[1] = static_cast<std::uint8_t>(v >> 8);
  out[2] = static_cast<std::uint8_t>(v >> 16);
  out[3] = static_cast<std::uint8_t>(v >> 24);
}

std::uint32_t get_u32_le(const std::uint8_t* in) {
  return std::uint32_t{in[0]} | (std::uint32_t{in[1]} << 8) | (std::uint32_t{in[2]} << 16) |
         (std::uint32_t{in[3]} << 24);
}

}  // namespace

Result<void> append_frame(std::vector<std::uint8_t>& out, std::span<const std::uint8_t> envelope,
                          std::size_t max_frame_bytes) {
  if (envelope.empty()) return fail("frame: the envelope is empty");
  if (envelope.size() > max_frame_bytes || envelope.size() > 0xffffffffu) {
    return fail("frame: the envelope has " + std::to_string(envelope.size()) +
                " bytes, more than the frame limit of " + std::to_string(max_frame_bytes));
  }
  const std::size_t at = out.size();
  out.resize(at + kFrameHeaderBytes + envelope.size());
  put_u32_le(out.data() + at, static_cast<std::uint32_t>(envelope.size()));
  std::memcpy(out.data() + at + kFrameHeaderBytes, envelope.data(), envelope.size());
  return {};
}

Result<std::vector<std::uint8_t>> frame(std::span<const std::uint8_t> envelope,
                                        std::size_t max_frame_bytes) {
  std::vector<std::uint8_t> out;
  out.reserve(kFrameHeaderBytes + envelope.size());
  if (auto r = append_frame(out, envelope, max_frame_bytes); !r) return std::unexpected(r.error());
  return out;
}

FrameReader::FrameReader(std::size_t max_frame_bytes) : max_frame_bytes_(max_frame_bytes) {}

Result<void> FrameReader::check_header(std::uint32_t len) {
  if (len == 0) {
    error_ = "frame header announces an empty frame (length 0)";
  } else if (len > max_frame_bytes_) {
    error_ = "frame header announces " + std::to_string(len) + " bytes, more than the limit of " +
             std::to_string(max_frame_bytes_) + " (corrupt stream or oversize message)";
  } else {
    return {};
  }
  failed_ = true;
  return fail(error_);
}

Result<void> FrameReader::feed(std::span<const std::uint8_t> bytes) {
  if (failed_) return fail(error_);
  // Compact: payloads handed out by pop() are invalidated here, as documented.
  if (read_ > 0) {
    buffer_.erase(buffer_.begin(), buffer_.begin() + static_cast<std::ptrdiff_t>(read_));
    read_ = 0;
  }
  buffer_.insert(buffer_.end(), bytes.begin(), bytes.end());
  // Every header now in the buffer is checked at once: a bad one fails the stream as soon as
  // its 4 bytes arrive (the complete frames before it can still be popped), and no more than
  // one announced, bounded frame is ever awaited.
  std::size_t at = 0;
  while (buffer_.size() - at >= kFrameHeaderBytes) {
    const std::uint32_t len = get_u32_le(buffer_.data() + at);
    if (auto ok = check_header(len); !ok) {
      good_end_ = at;
      return ok;
    }
    if (buffer_.size() - at - kFrameHeaderBytes < len) break;
    at += kFrameHeaderBytes + len;
  }
  return {};
}

std::optional<std::span<const std::uint8_t>> FrameReader::pop() {
  const std::size_t end = failed_ ? good_end_ : buffer_.size();
  if (read_ >= end || end - read_ < kFrameHeaderBytes) return std::nullopt;
  const std::uint32_t len = get_u32_le(buffer_.data() + read_);
  if (end - read_ - kFrameHeaderBytes < len) return std::nullopt;
  const std::span<const std::uint8_t> payload(buffer_.data() + read_ + kFrameHeaderBytes, len);
  read_ += kFrameHeaderBytes + len;
  return payload;
}

Result<const proto::Envelope*> open_envelope(std::span<const std::uint8_t> bytes,
                                             std::size_t max_bytes) {
  if (bytes.empty()) return fail("envelope: empty");
  if (bytes.size() > max_bytes) {
    return fail("envelope: " + std::to_string(bytes.size()) + " bytes, more than the limit of " +
                std::to_string(max_bytes));
  }
  if (bytes.size() < 8) {
    return fail("envelope: " + std::to_string(bytes.size()) +
                " bytes, too short for a FlatBuffer with its identifier");
  }
  if (!flatbuffers::BufferHasIdentifier(bytes.data(), proto::EnvelopeIdentifier())) {
    return fail("envelope: no \"VWLD\" identifier at bytes 4..7 (not a vw protocol message)");
  }
  flatbuffers::Verifier verifier(bytes.data(), bytes.size(), kVerifierMaxDepth, kVerifierMaxTables);
  if (!proto::VerifyEnvelopeBuffer(verifier)) {
    return fail("envelope: the FlatBuffers Verifier refused it (truncated or corrupt: offsets " +
                std::string("out of bounds, misaligned, too deep or too many tables)"));
  }
  const proto::Envelope* env = proto::GetEnvelope(bytes.data());
  if (env->message_type() == proto::Message::NONE || env->message() == nullptr) {
    return fail("envelope: carries no message");
  }
  return env;
}

Result<const proto::Envelope*> open_message(std::span<const std::uint8_t> bytes,
                                            std::size_t max_bytes) {
  auto env = open_envelope(bytes, max_bytes);
  if (!env) return env;
  if (auto ok = check_envelope(**env); !ok) return std::unexpected(ok.error());
  if ((*env)->message_type() != proto::Message::Meshes && bytes.size() > kMaxFrameBytes) {
    return fail(message_name((*env)->message_type()) + ": " + std::to_string(bytes.size()) +
                " bytes, more than the limit of " + std::to_string(kMaxFrameBytes) +
                " for anything but Meshes");
  }
  return env;
}

std::string message_name(proto::Message type) {
  const auto v = static_cast<unsigned>(type);
  if (v > static_cast<unsigned>(proto::Message::MAX)) return "Unknown(" + std::to_string(v) + ")";
  return proto::EnumNameMessage(type);
}

}  // namespace vw::net
