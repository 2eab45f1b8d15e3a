#pragma once
// The bus between region servers: one NATS connection (libnats), reconnecting by itself.
// Core subjects carry border traffic and handoffs; a JetStream key-value bucket holds the
// directory (directory.hpp). Nothing of libnats shows here.
//
// Threads: libnats delivers on its own threads; received messages queue here (bounded; the
// excess is dropped and counted) until the tick thread takes them with drain(). publish() and
// the key-value calls may be called from any one thread at a time.

#include <cstdint>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "vw/geometry/types.hpp"

namespace vw::server::region {

// The NATS server's credentials, when it wants them (nats-server --user U --pass P, or --auth
// TOKEN): in the URL (nats://U:P@HOST:PORT), or, to keep them off the command line (which every
// user of the machine can read in ps), in the environment variable VW_NATS_CREDS as "U:P" or a
// token. The URL's user information wins. Logs and errors show the URL with its password
// replaced by "***" (redacted_url).
inline constexpr const char* kNatsCredsEnv = "VW_NATS_CREDS";
std::string redacted_url(const std::string& url);

struct BusOptions {
  std::string url = "nats://127.0.0.1:4222";
  std::string name = "vwserver";   // the connection's name, as the NATS server shows it
  double connect_timeout = 2.0;    // s for the first connection (then: an error naming the URL)
  double reconnect_wait = 0.25;    // s between reconnection attempts, forever
  std::size_t max_queued = 65536;  // received messages not yet drained; more are dropped
};

struct BusMessage {
  std::string subject;
  std::vector<std::uint8_t> data;
};

struct BusStats {
  std::uint64_t messages_out = 0, bytes_out = 0;  // as published by this process
  std::uint64_t messages_in = 0, bytes_in = 0;    // as received (queued or dropped)
  std::uint64_t dropped = 0;                      // received while the queue was full
  std::uint64_t disconnects = 0, reconnects = 0;
  bool connected = false;
};

// One revision of a key in the bucket.
struct KvEntry {
  std::string value;
  std::uint64_t revision = 0;
  std::int64_t written_ns = 0;  // the NATS server's time of the write, ns since the Unix epoch
};

class Bus {
 public:
  // Connects (bounded by connect_timeout; the error names the URL and the fix).
  static Result<std::unique_ptr<Bus>> connect(const BusOptions& options);
  ~Bus();
  Bus(const Bus&) = delete;
  Bus& operator=(const Bus&) = delete;

  Result<void> publish(std::string_view subject, std::span<const std::uint8_t> data);
  // Messages on `subject` (NATS wildcards allowed) queue up for drain().
  Result<void> subscribe(std::string_view subject);
  // Everything received since the last drain, in arrival order.
  std::vector<BusMessage> drain();
  // Blocks until a message is queued or `seconds` pass (tests, tools); true if one is queued.
  bool wait(double seconds);
  // Round trip to the NATS server: everything published before has reached it.
  Result<void> flush(double seconds = 2.0);
  BusStats stats() const;

  // The JetStream key-value bucket (created if absent, file storage, `history` revisions kept).
  Result<void> open_bucket(const std::string& bucket, int history = 1);
  Result<std::optional<KvEntry>> kv_get(const std::string& key);  // nullopt: no such key
  // Writes only if the key does not exist; nullopt: it does.
  Result<std::optional<std::uint64_t>> kv_create(const std::string& key, std::string_view value);
  // Compare-and-set: writes only if the key's latest revision is `last`; nullopt: it is not
  // (someone else wrote since), the write did not happen.
  Result<std::optional<std::uint64_t>> kv_update(const std::string& key, std::string_view value,
                                                 std::uint64_t last);
  Result<std::vector<std::string>> kv_keys();

  struct Impl;

 private:
  explicit Bus(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace vw::server::region
