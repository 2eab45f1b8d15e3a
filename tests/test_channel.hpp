#pragma once
// A test client's half of the secure handshake (docs/PROTOCOL.md, section 4), over payloads:
// the Hello with an X25519 key (or a connect token), Accept, then sealed frames both ways.
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "vw/net/channel.hpp"
#include "vw/net/frames.hpp"
#include "vw/net/token.hpp"

namespace vwtest {

class ClientChannel {
 public:
  // The Hello to send: a key agreement, or the token's private part when `token` is given.
  std::vector<std::uint8_t> hello(vw::net::HelloInfo h,
                                  const std::optional<vw::net::ConnectToken>& token = {}) {
    if (token) {
      token_keys_ = token->client_keys();
      h.auth_token = vw::net::private_text(*token);
    } else if (h.key_exchange.empty()) {
      h.key_exchange.assign(kx_.public_key().begin(), kx_.public_key().end());
    }
    return vw::net::build_hello(h);
  }

  // One payload from the server (without its length prefix): the envelope, opened if sealed.
  // The Accept switches the channel to sealed frames.
  std::optional<std::vector<std::uint8_t>> receive(std::span<const std::uint8_t> payload) {
    if (sealed_) {
      auto plain = in_.open(payload);
      if (!plain) return std::nullopt;
      return std::move(*plain);
    }
    std::vector<std::uint8_t> bytes(payload.begin(), payload.end());
    auto env = vw::net::open_message(bytes);
    if (env && (*env)->message_type() == vw::proto::Message::Accept) {
      const auto* kx = (*env)->message_as_Accept()->key_exchange();
      if (token_keys_) {
        keys_ = *token_keys_;
      } else if (kx) {
        auto k = kx_.client_keys({kx->data(), kx->size()});
        if (!k) return std::nullopt;
        keys_ = *k;
      }
      out_ = vw::net::FrameSealer(keys_.tx, vw::net::Direction::ClientToServer);
      in_ = vw::net::FrameOpener(keys_.rx, vw::net::Direction::ServerToClient);
      sealed_ = true;
    }
    return bytes;
  }

  // A sealed frame's payload (what the server's FrameReader pops), or the envelope as it is
  // before Accept.
  std::vector<std::uint8_t> payload(std::span<const std::uint8_t> envelope) {
    auto f = frame(envelope);
    if (f.size() < vw::net::kFrameHeaderBytes) return {};
    return {f.begin() + vw::net::kFrameHeaderBytes, f.end()};
  }
  // The same with its length prefix, for a socket.
  std::vector<std::uint8_t> frame(std::span<const std::uint8_t> envelope) {
    if (sealed_) {
      auto f = out_.seal(envelope, vw::net::kMaxMeshesFrameBytes);
      return f ? *f : std::vector<std::uint8_t>{};
    }
    auto f = vw::net::frame(envelope, vw::net::kMaxMeshesFrameBytes);
    return f ? *f : std::vector<std::uint8_t>{};
  }

  bool sealed() const { return sealed_; }
  const vw::net::SessionKeys& keys() const { return keys_; }  // tx: ours, rx: the server's

 private:
  vw::net::KeyExchange kx_ = vw::net::KeyExchange::generate();
  std::optional<vw::net::SessionKeys> token_keys_;
  vw::net::SessionKeys keys_;
  vw::net::FrameSealer out_;
  vw::net::FrameOpener in_;
  bool sealed_ = false;
};

}  // namespace vwtest
