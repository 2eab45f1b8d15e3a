// The bus over libnats (nats.c 3.x): a connection that reconnects forever, a queue of received
// messages for the tick thread, and the JetStream key-value calls of the directory.
#include "vw/server/region/bus.hpp"

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdlib>
#include <deque>
#include <mutex>
#include <thread>

#include <nats/nats.h>
#include <spdlog/spdlog.h>

namespace vw::server::region {
namespace {

std::int64_t to_ms(double seconds) {
  return static_cast<std::int64_t>(seconds * 1000.0 + 0.5);
}

std::string text(natsStatus s) {
  natsStatus ignored = NATS_OK;
  const char* last = nats_GetLastError(&ignored);
  std::string out = natsStatus_GetText(s);
  if (last != nullptr && *last != '\0' && out != last) out += std::string(" (") + last + ")";
  return out;
}

// JetStream answers "no responders" while it is still starting, or for a moment after another
// process created the bucket: the request reached nobody (nothing was written), so it is tried
// again, for at most 2 s.
template <class F>
natsStatus with_retry(F call) {
  natsStatus s = call();
  for (int i = 0; i < 20 && s == NATS_NO_RESPONDERS; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
    s = call();
  }
  return s;
}

}  // namespace

struct Bus::Impl {
  BusOptions options;
  natsOptions* opts = nullptr;
  natsConnection* nc = nullptr;
  jsCtx* js = nullptr;
  kvStore* kv = nullptr;
  std::vector<natsSubscription*> subs;

  mutable std::mutex mutex;  // the queue and the receive counters
  std::condition_variable arrived;
  std::deque<BusMessage> queue;
  BusStats counted;  // messages/bytes in, dropped (under mutex)
  std::atomic<std::uint64_t> messages_out{0}, bytes_out{0}, disconnects{0}, reconnects{0};
  std::atomic<bool> closing{false};
  bool closed = false;  // the closed callback ran: no callback can come after it (under mutex)

  ~Impl() {
    closing = true;
    for (natsSubscription* s : subs) natsSubscription_Destroy(s);
    if (kv != nullptr) kvStore_Destroy(kv);
    if (js != nullptr) jsCtx_Destroy(js);
    if (nc != nullptr) {
      natsConnection_Close(nc);
      // libnats runs callbacks on its own thread, in order: after the closed one, none touch us.
      std::unique_lock lock(mutex);
      arrived.wait_for(lock, std::chrono::seconds(2), [&] { return closed; });
      lock.unlock();
      natsConnection_Destroy(nc);
    }
    if (opts != nullptr) natsOptions_Destroy(opts);
  }

  static void on_message(natsConnection*, natsSubscription*, natsMsg* msg, void* closure) {
    auto* self = static_cast<Impl*>(closure);
    const auto* data = reinterpret_cast<const std::uint8_t*>(natsMsg_GetData(msg));
    const auto len = static_cast<std::size_t>(natsMsg_GetDataLength(msg));
    {
      std::lock_guard lock(self->mutex);
      ++self->counted.messages_in;
      self->counted.bytes_in += len;
      if (self->queue.size() >= self->options.max_queued) {
        ++self->counted.dropped;
      } else {
        self->queue.push_back(
            {natsMsg_GetSubject(msg), std::vector<std::uint8_t>(data, data + len)});
      }
    }
    self->arrived.notify_one();
    natsMsg_Destroy(msg);
  }
  static void on_closed(natsConnection*, void* closure) {
    auto* self = static_cast<Impl*>(closure);
    {
      std::lock_guard lock(self->mutex);
      self->closed = true;
    }
    self->arrived.notify_all();
  }
  static void on_disconnected(natsConnection*, void* closure) {
    auto* self = static_cast<Impl*>(closure);
    if (self->closing) return;
    ++self->disconnects;
    spdlog::warn("bus: lost the NATS server at {}; reconnecting every {} s",
                 redacted_url(self->options.url), self->options.reconnect_wait);
  }
  static void on_reconnected(natsConnection*, void* closure) {
    auto* self = static_cast<Impl*>(closure);
    ++self->reconnects;
    spdlog::info("bus: reconnected to {}", redacted_url(self->options.url));
  }

  Result<void> need_bucket() const {
    if (kv == nullptr) return fail("bus: no key-value bucket open (open_bucket first)");
    return {};
  }
};

Bus::Bus(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
Bus::~Bus() = default;

std::string redacted_url(const std::string& url) {
  const auto scheme = url.find("://");
  const auto from = scheme == std::string::npos ? 0 : scheme + 3;
  const auto at = url.find('@', from);
  if (at == std::string::npos) return url;
  const auto colon = url.find(':', from);
  if (colon == std::string::npos || colon > at) return url.substr(0, from) + "***" + url.substr(at);
  return url.substr(0, colon + 1) + "***" + url.substr(at);
}

Result<std::unique_ptr<Bus>> Bus::connect(const BusOptions& options) {
  auto impl = std::make_unique<Impl>();
  impl->options = options;
  Impl* raw = impl.get();
  natsStatus s = natsOptions_Create(&raw->opts);
  if (s == NATS_OK) s = natsOptions_SetURL(raw->opts, options.url.c_str());
  if (s == NATS_OK) s = natsOptions_SetName(raw->opts, options.name.c_str());
  if (s == NATS_OK) s = natsOptions_SetTimeout(raw->opts, to_ms(options.connect_timeout));
  if (s == NATS_OK) s = natsOptions_SetAllowReconnect(raw->opts, true);
  if (s == NATS_OK) s = natsOptions_SetMaxReconnect(raw->opts, -1);  // forever
  if (s == NATS_OK) s = natsOptions_SetReconnectWait(raw->opts, to_ms(options.reconnect_wait));
  if (s == NATS_OK) s = natsOptions_SetDisconnectedCB(raw->opts, &Impl::on_disconnected, raw);
  if (s == NATS_OK) s = natsOptions_SetReconnectedCB(raw->opts, &Impl::on_reconnected, raw);
  if (s == NATS_OK) s = natsOptions_SetClosedCB(raw->opts, &Impl::on_closed, raw);
  const std::string shown = redacted_url(options.url);
  const char* creds = std::getenv(kNatsCredsEnv);
  const bool url_has_user = options.url.find('@') != std::string::npos;
  if (s == NATS_OK && creds != nullptr && *creds != '\0' && !url_has_user) {
    const std::string c = creds;
    const auto colon = c.find(':');
    s = colon == std::string::npos ? natsOptions_SetToken(raw->opts, c.c_str())
                                   : natsOptions_SetUserInfo(raw->opts, c.substr(0, colon).c_str(),
                                                             c.substr(colon + 1).c_str());
  }
  if (s != NATS_OK) return fail("bus: --nats " + shown + ": " + text(s));
  s = natsConnection_Connect(&raw->nc, raw->opts);
  if (s != NATS_OK) {
    raw->nc = nullptr;  // nothing to close: no callback will come
    const std::string why = text(s);
    if (s == NATS_NOT_PERMITTED || why.find("uthorization") != std::string::npos) {
      return fail("bus: the NATS server at --nats " + shown + " refused " +
                  (url_has_user ? "the URL's user and password"
                   : creds != nullptr && *creds != '\0'
                       ? std::string("the credentials in ") + kNatsCredsEnv
                       : std::string("to connect without credentials")) +
                  ": " + why + " (give them as --nats nats://USER:PASSWORD@HOST:PORT, or in " +
                  kNatsCredsEnv + " as USER:PASSWORD or a token)");
    }
    return fail("bus: cannot reach the NATS server at --nats " + shown + ": " + why +
                " (start it: nats-server -js -a 127.0.0.1, or give its URL with --nats)");
  }
  return std::unique_ptr<Bus>(new Bus(std::move(impl)));
}

Result<void> Bus::publish(std::string_view subject, std::span<const std::uint8_t> data) {
  const std::string subj(subject);
  const natsStatus s =
      natsConnection_Publish(impl_->nc, subj.c_str(), data.data(), static_cast<int>(data.size()));
  if (s != NATS_OK) return fail("bus: publish on " + subj + ": " + text(s));
  ++impl_->messages_out;
  impl_->bytes_out += data.size();
  return {};
}

Result<void> Bus::subscribe(std::string_view subject) {
  const std::string subj(subject);
  natsSubscription* sub = nullptr;
  natsStatus s =
      natsConnection_Subscribe(&sub, impl_->nc, subj.c_str(), &Impl::on_message, impl_.get());
  // libnats' own pending limit would drop silently below ours: lift it, ours is the bound.
  if (s == NATS_OK) s = natsSubscription_SetPendingLimits(sub, -1, -1);
  if (s != NATS_OK) {
    if (sub != nullptr) natsSubscription_Destroy(sub);
    return fail("bus: subscribe to " + subj + ": " + text(s));
  }
  impl_->subs.push_back(sub);
  return {};
}

std::vector<BusMessage> Bus::drain() {
  std::lock_guard lock(impl_->mutex);
  std::vector<BusMessage> out(std::make_move_iterator(impl_->queue.begin()),
                              std::make_move_iterator(impl_->queue.end()));
  impl_->queue.clear();
  return out;
}

bool Bus::wait(double seconds) {
  std::unique_lock lock(impl_->mutex);
  return impl_->arrived.wait_for(lock, std::chrono::duration<double>(seconds),
                                 [&] { return !impl_->queue.empty(); });
}

Result<void> Bus::flush(double seconds) {
  const natsStatus s = natsConnection_FlushTimeout(impl_->nc, to_ms(seconds));
  if (s != NATS_OK)
    return fail("bus: flush to " + redacted_url(impl_->options.url) + ": " + text(s));
  return {};
}

BusStats Bus::stats() const {
  BusStats out;
  {
    std::lock_guard lock(impl_->mutex);
    out = impl_->counted;
  }
  out.messages_out = impl_->messages_out;
  out.bytes_out = impl_->bytes_out;
  out.disconnects = impl_->disconnects;
  out.reconnects = impl_->reconnects;
  out.connected = natsConnection_Status(impl_->nc) == NATS_CONN_STATUS_CONNECTED;
  return out;
}

Result<void> Bus::open_bucket(const std::string& bucket, int history) {
  natsStatus s = NATS_OK;
  if (impl_->js == nullptr) s = natsConnection_JetStream(&impl_->js, impl_->nc, nullptr);
  if (s != NATS_OK)
    return fail("bus: JetStream at " + redacted_url(impl_->options.url) + ": " + text(s));
  if (impl_->kv != nullptr) {
    kvStore_Destroy(impl_->kv);
    impl_->kv = nullptr;
  }
  s = with_retry([&] { return js_KeyValue(&impl_->kv, impl_->js, bucket.c_str()); });
  if (s == NATS_NOT_FOUND) {
    kvConfig cfg;
    kvConfig_Init(&cfg);
    cfg.Bucket = bucket.c_str();
    cfg.History = static_cast<std::uint8_t>(history);
    cfg.StorageType = js_FileStorage;
    s = with_retry([&] { return js_CreateKeyValue(&impl_->kv, impl_->js, &cfg); });
    // Another server created it at the same moment ("subjects overlap"): open theirs.
    if (s != NATS_OK) {
      impl_->kv = nullptr;
      s = with_retry([&] { return js_KeyValue(&impl_->kv, impl_->js, bucket.c_str()); });
    }
  }
  if (s != NATS_OK) {
    impl_->kv = nullptr;
    return fail("bus: key-value bucket " + bucket + " at " + redacted_url(impl_->options.url) +
                ": " + text(s) + " (is JetStream on? start nats-server with -js)");
  }
  return {};
}

Result<std::optional<KvEntry>> Bus::kv_get(const std::string& key) {
  if (auto r = impl_->need_bucket(); !r) return std::unexpected(r.error());
  kvEntry* e = nullptr;
  const natsStatus s = with_retry([&] { return kvStore_Get(&e, impl_->kv, key.c_str()); });
  if (s == NATS_NOT_FOUND) return std::optional<KvEntry>{};
  if (s != NATS_OK) return fail("bus: get " + key + ": " + text(s));
  KvEntry out;
  out.value.assign(static_cast<const char*>(kvEntry_Value(e)),
                   static_cast<std::size_t>(kvEntry_ValueLen(e)));
  out.revision = kvEntry_Revision(e);
  out.written_ns = kvEntry_Created(e);
  const bool deleted = kvEntry_Operation(e) != kvOp_Put;
  kvEntry_Destroy(e);
  if (deleted) return std::optional<KvEntry>{};
  return std::optional<KvEntry>{std::move(out)};
}

Result<std::optional<std::uint64_t>> Bus::kv_create(const std::string& key,
                                                    std::string_view value) {
  if (auto r = impl_->need_bucket(); !r) return std::unexpected(r.error());
  std::uint64_t rev = 0;
  const natsStatus s = with_retry([&] {
    return kvStore_Create(&rev, impl_->kv, key.c_str(), value.data(),
                          static_cast<int>(value.size()));
  });
  if (s == NATS_OK) return std::optional<std::uint64_t>{rev};
  const std::string why = text(s);
  // Refused because the key exists, or the bus failed: reading the key tells them apart.
  auto now = kv_get(key);
  if (now && *now) return std::optional<std::uint64_t>{};
  return fail("bus: create " + key + ": " + why);
}

Result<std::optional<std::uint64_t>> Bus::kv_update(const std::string& key, std::string_view value,
                                                    std::uint64_t last) {
  if (auto r = impl_->need_bucket(); !r) return std::unexpected(r.error());
  std::uint64_t rev = 0;
  const natsStatus s = with_retry([&] {
    return kvStore_Update(&rev, impl_->kv, key.c_str(), value.data(),
                          static_cast<int>(value.size()), last);
  });
  if (s == NATS_OK) return std::optional<std::uint64_t>{rev};
  const std::string why = text(s);
  // Refused because someone wrote since `last`, or the bus failed: the key's revision tells.
  auto now = kv_get(key);
  if (now && (!*now || (*now)->revision != last)) return std::optional<std::uint64_t>{};
  return fail("bus: update " + key + " at revision " + std::to_string(last) + ": " + why);
}

Result<std::vector<std::string>> Bus::kv_keys() {
  if (auto r = impl_->need_bucket(); !r) return std::unexpected(r.error());
  kvKeysList list{};
  const natsStatus s = with_retry([&] { return kvStore_Keys(&list, impl_->kv, nullptr); });
  if (s == NATS_NOT_FOUND) return std::vector<std::string>{};
  if (s != NATS_OK) return fail("bus: keys: " + text(s));
  std::vector<std::string> out(list.Keys, list.Keys + list.Count);
  kvKeysList_Destroy(&list);
  return out;
}

}  // namespace vw::server::region
