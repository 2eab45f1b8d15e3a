// GET /metrics and GET /healthz: the Prometheus text (checked by a strict parser written here,
// and by promtool when it is installed), the HTTP request parser, and the listener of a real
// server over loopback, spoken to with plain POSIX sockets. Every socket has a deadline.
#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <poll.h>
#include <signal.h>
#include <spawn.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <map>
#include <optional>
#include <regex>
#include <set>
#include <string>
#include <thread>
#include <variant>
#include <vector>

#include <gtest/gtest.h>

#include "test_server_world.hpp"

#include "cli_runner.hpp"
#include "server_harness.hpp"
#include "server_process.hpp"
#include "vw/server/config.hpp"
#include "vw/server/http.hpp"
#include "vw/server/metrics.hpp"
#include "vw/server/server.hpp"

namespace {

using namespace vw;
using namespace vwtest;
using Clock = std::chrono::steady_clock;
using namespace std::chrono_literals;

// ---- a strict parser of the Prometheus text exposition format (0.0.4) ----

struct Sample {
  std::string name;
  std::map<std::string, std::string> labels;
  double value = 0;
};

struct Exposition {
  std::map<std::string, std::string> types;  // family -> counter, gauge, histogram, ...
  std::map<std::string, std::string> help;
  std::vector<Sample> samples;
  // "name" or "name{a=\"x\",b=\"y\"}" (labels sorted) -> value
  std::map<std::string, double> series;

  double at(const std::string& key) const {
    auto it = series.find(key);
    return it == series.end() ? std::nan("") : it->second;
  }
  double total(const std::string& name) const {  // summed over every label set
    double sum = 0;
    for (const auto& s : samples) {
      if (s.name == name) sum += s.value;
    }
    return sum;
  }
};

bool valid_metric_name(const std::string& s) {
  static const std::regex re("[a-zA-Z_:][a-zA-Z0-9_:]*");
  return std::regex_match(s, re);
}
bool valid_label_name(const std::string& s) {
  static const std::regex re("[a-zA-Z_][a-zA-Z0-9_]*");
  return std::regex_match(s, re) && !s.starts_with("__");
}

std::optional<double> parse_value(const std::string& s) {
  if (s == "+Inf" || s == "Inf") return HUGE_VAL;
  if (s == "-Inf") return -HUGE_VAL;
  if (s == "NaN") return std::nan("");
  if (s.empty()) return std::nullopt;
  char* end = nullptr;
  const double v = std::strtod(s.c_str(), &end);
  if (end != s.c_str() + s.size()) return std::nullopt;
  return v;
}

std::string series_key(const std::string& name, const std::map<std::string, std::string>& l) {
  if (l.empty()) return name;
  std::string k = name + "{";
  bool first = true;
  for (const auto& [n, v] : l) {
    if (!first) k += ",";
    first = false;
    k += n + "=\"" + v + "\"";
  }
  return k + "}";
}

// The family a sample belongs to, given the declared types.
std::optional<std::string> family_of(const std::string& name,
                                     const std::map<std::string, std::string>& types) {
  if (types.contains(name)) return name;
  for (const char* suffix : {"_bucket", "_sum", "_count"}) {
    const std::string sfx = suffix;
    if (name.size() > sfx.size() && name.ends_with(sfx)) {
      const std::string base = name.substr(0, name.size() - sfx.size());
      auto it = types.find(base);
      if (it != types.end() && (it->second == "histogram" || it->second == "summary")) {
        if (sfx == "_bucket" && it->second != "histogram") return std::nullopt;
        return base;
      }
    }
  }
  return std::nullopt;
}

// Parses `text`, or a message naming the first line that breaks the format.
std::variant<Exposition, std::string> parse_exposition(const std::string& text) {
  Exposition e;
  if (text.empty() || text.back() != '\n') return std::string("the text must end with a newline");
  std::set<std::string> families_done;  // families whose samples ended (no interleaving)
  std::string current;                  // the family of the samples being read
  std::size_t pos = 0;
  int lineno = 0;
  while (pos < text.size()) {
    const auto nl = text.find('\n', pos);
    const std::string line = text.substr(pos, nl - pos);
    pos = nl + 1;
    ++lineno;
    auto bad = [&](const std::string& why) {
      return std::string("line ") + std::to_string(lineno) + ": " + why + ": " + line;
    };
    if (line.empty()) return bad("empty line");
    if (line.front() == '#') {
      static const std::regex meta(R"(# (HELP|TYPE) ([^ ]+) ?(.*))");
      std::smatch m;
      if (!std::regex_match(line, m, meta)) return bad("a comment other than HELP or TYPE");
      const std::string name = m[2];
      if (!valid_metric_name(name)) return bad("bad metric name");
      if (families_done.contains(name) || current == name) {
        return bad("HELP/TYPE after the family's samples");
      }
      if (m[1] == "HELP") {
        if (e.help.contains(name)) return bad("second HELP");
        const std::string h = m[3];
        for (std::size_t i = 0; i < h.size(); ++i) {
          if (h[i] == '\\' && (i + 1 >= h.size() || (h[i + 1] != '\\' && h[i + 1] != 'n'))) {
            return bad("bad escape in HELP");
          }
          if (h[i] == '\\') ++i;
        }
        e.help[name] = h;
      } else {
        static const std::set<std::string> kinds = {"counter", "gauge", "histogram", "summary",
                                                    "untyped"};
        if (!kinds.contains(m[3])) return bad("unknown TYPE");
        if (e.types.contains(name)) return bad("second TYPE");
        e.types[name] = m[3];
      }
      continue;
    }
    // name{labels} value [timestamp]
    Sample s;
    std::size_t i = 0;
    while (i < line.size() && line[i] != '{' && line[i] != ' ') ++i;
    s.name = line.substr(0, i);
    if (!valid_metric_name(s.name)) return bad("bad metric name");
    if (i < line.size() && line[i] == '{') {
      ++i;
      for (;;) {
        if (i < line.size() && line[i] == '}') {
          ++i;
          break;
        }
        std::size_t j = i;
        while (j < line.size() && line[j] != '=') ++j;
        const std::string lname = line.substr(i, j - i);
        if (!valid_label_name(lname)) return bad("bad label name '" + lname + "'");
        if (j + 1 >= line.size() || line[j + 1] != '"') return bad("label value not quoted");
        j += 2;
        std::string value;
        bool closed = false;
        while (j < line.size()) {
          const char c = line[j];
          if (c == '\\') {
            if (j + 1 >= line.size()) return bad("dangling backslash");
            const char n = line[j + 1];
            if (n == '\\') {
              value += '\\';
            } else if (n == '"') {
              value += '"';
            } else if (n == 'n') {
              value += '\n';
            } else {
              return bad("bad escape in a label value");
            }
            j += 2;
          } else if (c == '"') {
            closed = true;
            ++j;
            break;
          } else {
            value += c;
            ++j;
          }
        }
        if (!closed) return bad("unterminated label value");
        if (s.labels.contains(lname)) return bad("repeated label");
        s.labels[lname] = value;
        if (j < line.size() && line[j] == ',') {
          ++j;
        } else if (j >= line.size() || line[j] != '}') {
          return bad("expected , or } after a label");
        }
        i = j;
      }
    }
    if (i >= line.size() || line[i] != ' ') return bad("no space before the value");
    ++i;
    const std::string rest = line.substr(i);
    const auto sp = rest.find(' ');
    const auto value = parse_value(rest.substr(0, sp));
    if (!value) return bad("bad value");
    if (sp != std::string::npos) {
      const std::string ts = rest.substr(sp + 1);
      if (ts.empty() || ts.find_first_not_of("-0123456789") != std::string::npos) {
        return bad("bad timestamp");
      }
    }
    s.value = *value;
    const auto family = family_of(s.name, e.types);
    if (!family) return bad("no TYPE line declares this sample's family");
    if (*family != current) {
      if (families_done.contains(*family)) return bad("the family's samples are interleaved");
      if (!current.empty()) families_done.insert(current);
      current = *family;
    }
    const std::string& type = e.types[*family];
    if (type == "counter") {
      if (!s.name.ends_with("_total")) return bad("a counter whose name does not end in _total");
      if (!(s.value >= 0)) return bad("a negative counter");
    }
    if (type == "histogram" && s.name.ends_with("_bucket") && !s.labels.contains("le")) {
      return bad("a bucket without le");
    }
    const std::string key = series_key(s.name, s.labels);
    if (e.series.contains(key)) return bad("a repeated series");
    e.series[key] = s.value;
    e.samples.push_back(std::move(s));
  }
  // Histograms: cumulative buckets in increasing le, the last +Inf, equal to _count.
  for (const auto& [family, type] : e.types) {
    if (type != "histogram") continue;
    std::map<std::string, std::vector<std::pair<double, double>>> buckets;  // by other labels
    std::map<std::string, double> counts;
    for (const Sample& s : e.samples) {
      auto others = s.labels;
      others.erase("le");
      const std::string k = series_key("", others);
      if (s.name == family + "_bucket") {
        buckets[k].emplace_back(*parse_value(s.labels.at("le")), s.value);
      } else if (s.name == family + "_count") {
        counts[k] = s.value;
      }
    }
    if (buckets.empty()) return family + ": a histogram without buckets";
    for (const auto& [k, b] : buckets) {
      for (std::size_t i = 1; i < b.size(); ++i) {
        if (!(b[i].first > b[i - 1].first)) return family + ": le not increasing";
        if (b[i].second < b[i - 1].second) return family + ": buckets not cumulative";
      }
      if (!std::isinf(b.back().first)) return family + ": the last bucket is not le=\"+Inf\"";
      if (!counts.contains(k)) return family + ": no _count";
      if (counts[k] != b.back().second) return family + ": +Inf bucket != _count";
      if (!e.series.contains(series_key(family + "_sum", {}))) return family + ": no _sum";
    }
  }
  return e;
}

Exposition must_parse(const std::string& text) {
  auto parsed = parse_exposition(text);
  if (auto* err = std::get_if<std::string>(&parsed)) {
    ADD_FAILURE() << *err << "\n--- text ---\n" << text;
    return {};
  }
  return std::get<Exposition>(parsed);
}

server::ServerStats sample_stats() {
  server::ServerStats s;
  s.clients = 3;
  s.connections = 4;
  s.steps = 1000;
  s.pumps = 990;
  s.late_ticks = 2;
  s.dropped_steps = 1;
  s.bytes_in = 12345;
  s.bytes_out = 678901;
  s.core.joined = 5;
  s.core.left = 1;
  s.core.dropped = 1;
  s.core.dropped_by_code[static_cast<std::size_t>(proto::ErrorCode::Timeout)] = 1;
  s.core.datagrams_in = 800;
  s.core.datagram_faults[static_cast<std::size_t>(net::DatagramFault::BadTag)] = 7;
  s.core.datagrams_unknown_client = 2;
  s.datagrams_oversize = 1;
  s.core.inputs_stale = 4;
  s.core.corrections = 3;
  s.core.bodies_sent = 9000;
  s.core.last_tick_bodies_sent = 30;
  s.core.last_tick_clients_sent = 3;
  s.last_phases.interest = 0.25;  // ms
  s.interest_seconds_total = 0.5;
  s.last_checkpoint_ms = 12;
  s.checkpoints = 2;
  for (double t : {0.0001, 0.0007, 0.003, 0.003, 0.012, 0.02, 0.5}) s.tick_seconds.observe(t);
  return s;
}

TEST(Metrics, RenderedTextParsesStrictly) {
  const std::string text = server::render_metrics(sample_stats());
  const Exposition e = must_parse(text);
  EXPECT_EQ(e.at("vw_clients"), 3);
  EXPECT_EQ(e.types.at("vw_clients"), "gauge");
  EXPECT_EQ(e.at("vw_connections"), 4);
  EXPECT_EQ(e.at("vw_joins_total"), 5);
  EXPECT_EQ(e.types.at("vw_joins_total"), "counter");
  EXPECT_EQ(e.at("vw_leaves_total"), 1);
  EXPECT_EQ(e.at(R"(vw_drops_total{reason="Timeout"})"), 1);
  EXPECT_EQ(e.at(R"(vw_drops_total{reason="RateLimited"})"), 0);
  EXPECT_EQ(e.at(R"(vw_datagrams_rejected_total{reason="bad_tag"})"), 7);
  EXPECT_EQ(e.at(R"(vw_datagrams_rejected_total{reason="unknown_client"})"), 2);
  EXPECT_EQ(e.at(R"(vw_datagrams_rejected_total{reason="oversize"})"), 1);
  EXPECT_EQ(e.at(R"(vw_datagrams_rejected_total{reason="inbox_full"})"), 0);
  EXPECT_EQ(e.at(R"(vw_inputs_rejected_total{reason="stale"})"), 4);
  EXPECT_EQ(e.at(R"(vw_inputs_rejected_total{reason="corrected"})"), 3);
  EXPECT_EQ(e.at(R"(vw_inputs_rejected_total{reason="rate_limited"})"), 0);
  EXPECT_EQ(e.at("vw_steps_total"), 1000);
  EXPECT_EQ(e.at("vw_late_ticks_total"), 2);
  EXPECT_EQ(e.at("vw_dropped_steps_total"), 1);
  EXPECT_EQ(e.at("vw_bytes_in_total"), 12345);
  EXPECT_EQ(e.at("vw_bytes_out_total"), 678901);
  EXPECT_EQ(e.at("vw_datagrams_in_total"), 800);
  EXPECT_DOUBLE_EQ(e.at("vw_interest_seconds"), 0.00025);
  EXPECT_DOUBLE_EQ(e.at("vw_interest_seconds_total"), 0.5);
  EXPECT_EQ(e.at("vw_bodies_sent_per_client"), 10);
  EXPECT_EQ(e.at("vw_bodies_sent_total"), 9000);
  EXPECT_DOUBLE_EQ(e.at("vw_checkpoint_seconds"), 0.012);
  EXPECT_EQ(e.at("vw_checkpoints_total"), 2);
  EXPECT_EQ(e.at("vw_checkpoint_failures_total"), 0);
  // The histogram: 7 observations, one over 0.1 s, two at or under 1 ms.
  EXPECT_EQ(e.types.at("vw_tick_seconds"), "histogram");
  EXPECT_EQ(e.at("vw_tick_seconds_count"), 7);
  EXPECT_EQ(e.at(R"(vw_tick_seconds_bucket{le="+Inf"})"), 7);
  EXPECT_EQ(e.at(R"(vw_tick_seconds_bucket{le="0.1"})"), 6);
  EXPECT_EQ(e.at(R"(vw_tick_seconds_bucket{le="0.001"})"), 2);
  EXPECT_EQ(e.at(R"(vw_tick_seconds_bucket{le="0.0005"})"), 1);
  EXPECT_NEAR(e.at("vw_tick_seconds_sum"), 0.5388, 1e-9);
  // Every family has HELP and TYPE, and every name has the prefix.
  for (const auto& [name, type] : e.types) {
    EXPECT_TRUE(name.starts_with("vw_")) << name;
    EXPECT_TRUE(e.help.contains(name)) << name;
    if (type == "counter") {
      EXPECT_TRUE(name.ends_with("_total")) << name;
    }
  }
}

TEST(Metrics, DefaultStatsParseToo) {
  const Exposition e = must_parse(server::render_metrics(server::ServerStats{}));
  EXPECT_EQ(e.at("vw_tick_seconds_count"), 0);
  EXPECT_EQ(e.at("vw_bodies_sent_per_client"), 0);  // no division by zero
  EXPECT_EQ(e.total("vw_drops_total"), 0);
  EXPECT_EQ(e.series.count(R"(vw_drops_total{reason="None"})"), 1u);
}

TEST(Metrics, TheStrictParserRejectsBrokenText) {
  const char* broken[] = {
      "vw_x 1\n",                                // no TYPE
      "# TYPE vw_x gauge\nvw_x{a=\"b} 1\n",      // unterminated label
      "# TYPE vw_x gauge\nvw_x{a=\"\\q\"} 1\n",  // bad escape
      "# TYPE vw_x gauge\nvw_x one\n",           // bad value
      "# TYPE vw_x counter\nvw_x 1\n",           // counter without _total
      "# TYPE 1x gauge\n1x 1\n",                 // bad name
      "# TYPE vw_x gauge\nvw_x 1",               // no final newline
      "# TYPE vw_h histogram\nvw_h_bucket{le=\"1\"} 2\nvw_h_bucket{le=\"+Inf\"} 1\n"
      "vw_h_sum 1\nvw_h_count 1\n",  // not cumulative
      "# TYPE vw_h histogram\nvw_h_bucket{le=\"1\"} 1\nvw_h_sum 1\nvw_h_count 1\n",  // no +Inf
      "# TYPE vw_h histogram\nvw_h_bucket{le=\"+Inf\"} 2\nvw_h_sum 1\nvw_h_count 1\n",
      "# TYPE vw_x gauge\n# TYPE vw_y gauge\nvw_x 1\nvw_y 1\nvw_x{a=\"b\"} 2\n",  // interleaved
  };
  for (const char* t : broken) {
    EXPECT_TRUE(std::holds_alternative<std::string>(parse_exposition(t))) << t;
  }
  EXPECT_TRUE(std::holds_alternative<Exposition>(parse_exposition(
      "# HELP vw_x a \\\\ b\n# TYPE vw_x gauge\nvw_x{a=\"q\\\"\\n\\\\\"} -1.5e-3\n")));
}

TEST(Metrics, LabelValuesAreEscaped) {
  EXPECT_EQ(server::escape_label_value("a\"b\\c\nd"), "a\\\"b\\\\c\\nd");
  const std::string text = "# HELP vw_x x\n# TYPE vw_x gauge\nvw_x{reason=\"" +
                           server::escape_label_value("a\"b\\c\nd") + "\"} 1\n";
  const Exposition e = must_parse(text);
  ASSERT_EQ(e.samples.size(), 1u);
  EXPECT_EQ(e.samples[0].labels.at("reason"), "a\"b\\c\nd");
}

// promtool (Prometheus' own checker), only when it is installed: not faked otherwise.
TEST(Metrics, PromtoolAcceptsTheTextIfInstalled) {
  if (std::system("command -v promtool >/dev/null 2>&1") != 0) {
    GTEST_SKIP() << "promtool is not installed";
  }
  char path[] = "/tmp/vw-metrics-XXXXXX";
  const int fd = mkstemp(path);
  ASSERT_GE(fd, 0);
  const std::string text = server::render_metrics(sample_stats());
  ASSERT_EQ(write(fd, text.data(), text.size()), static_cast<ssize_t>(text.size()));
  close(fd);
  const int rc = std::system(("promtool check metrics < " + std::string(path)).c_str());
  std::remove(path);
  EXPECT_EQ(rc, 0);
}

TEST(Metrics, HttpPortFlag) {
  auto parse = [](std::vector<const char*> args) {
    args.insert(args.begin(), "vwserver");
    return server::parse_command_line(static_cast<int>(args.size()), args.data());
  };
  auto off = parse({});
  ASSERT_TRUE(std::holds_alternative<server::ServerConfig>(off));
  EXPECT_FALSE(std::get<server::ServerConfig>(off).http_port);
  auto zero = parse({"--http-port", "0"});
  ASSERT_TRUE(std::holds_alternative<server::ServerConfig>(zero));
  EXPECT_FALSE(std::get<server::ServerConfig>(zero).http_port);
  auto on = parse({"--http-port", "9100"});
  ASSERT_TRUE(std::holds_alternative<server::ServerConfig>(on));
  EXPECT_EQ(std::get<server::ServerConfig>(on).http_port, std::optional<std::uint16_t>(9100));
  auto bad = parse({"--http-port", "70000"});
  ASSERT_TRUE(std::holds_alternative<server::CommandLineExit>(bad));
  EXPECT_NE(std::get<server::CommandLineExit>(bad).message.find("--http-port"), std::string::npos);
  const RunResult help = run(VWSERVER_PATH, "--help");
  EXPECT_EQ(help.status, 0);
  EXPECT_NE(help.out.find("--http-port"), std::string::npos);
}

// ---- the pure HTTP request parser ----

TEST(MetricsHttp, ParsesRequestHeads) {
  using server::http::Parse;
  using server::http::parse_request;
  auto ok = parse_request("GET /metrics?x=1 HTTP/1.1\r\nHost: a\r\nAccept: */*\r\n\r\n");
  EXPECT_EQ(ok.status, Parse::Complete);
  EXPECT_EQ(ok.request.method, "GET");
  EXPECT_EQ(ok.request.target, "/metrics?x=1");
  EXPECT_EQ(ok.request.path, "/metrics");
  EXPECT_EQ(parse_request("\r\nGET / HTTP/1.0\n\n").status, Parse::Complete);  // bare LF
  EXPECT_EQ(parse_request("GET /metrics HTTP/1.1\r\nHost: a\r\n").status, Parse::Incomplete);
  EXPECT_EQ(parse_request("GET /metr").status, Parse::Incomplete);
  EXPECT_EQ(parse_request("").status, Parse::Incomplete);
  for (const char* bad :
       {"GET\r\n\r\n", "GET /metrics\r\n\r\n", "GET /metrics HTTP/2.0\r\n\r\n",
        "GET metrics HTTP/1.1\r\n\r\n", "GET  /metrics HTTP/1.1\r\n\r\n",
        "G(T /metrics HTTP/1.1\r\n\r\n", "GET /metrics HTTP/1.1\r\nNoColon\r\n\r\n",
        "GET /metrics HTTP/1.1\r\nBad Name: x\r\n\r\n", "GET /metrics HTTP/1.1\r\nX: a\rb\r\n\r\n",
        "\x16\x03\x01\x02\x05\r\n"}) {
    EXPECT_EQ(parse_request(bad).status, Parse::Bad) << bad;
  }
  const std::string huge = "GET /metrics HTTP/1.1\r\nX: " + std::string(9000, 'a');
  EXPECT_EQ(parse_request(huge).status, Parse::TooLarge);
  std::string many = "GET /metrics HTTP/1.1\r\n";
  while (many.size() <= server::http::kMaxHeaderBytes) many += "X-Filler: 0123456789\r\n";
  EXPECT_EQ(parse_request(many + "\r\n").status, Parse::TooLarge);
}

TEST(MetricsHttp, RespondsWithTheRightStatus) {
  namespace http = server::http;
  bool healthy = false;
  http::Handlers h{.metrics = [] { return std::string("# TYPE vw_x gauge\nvw_x 1\n"); },
                   .healthy = [&] { return healthy; },
                   .file = {}};
  auto status = [&](std::string_view req) {
    const std::string r = http::respond(http::parse_request(req), h);
    return r.substr(0, r.find("\r\n"));
  };
  EXPECT_EQ(status("GET /metrics HTTP/1.1\r\n\r\n"), "HTTP/1.1 200 OK");
  EXPECT_EQ(status("GET /healthz HTTP/1.1\r\n\r\n"), "HTTP/1.1 503 Service Unavailable");
  healthy = true;
  EXPECT_EQ(status("GET /healthz HTTP/1.1\r\n\r\n"), "HTTP/1.1 200 OK");
  EXPECT_EQ(status("GET /other HTTP/1.1\r\n\r\n"), "HTTP/1.1 404 Not Found");
  EXPECT_EQ(status("POST /metrics HTTP/1.1\r\n\r\n"), "HTTP/1.1 405 Method Not Allowed");
  EXPECT_EQ(status("nonsense\r\n\r\n"), "HTTP/1.1 400 Bad Request");
  EXPECT_EQ(status("GET /metrics HTTP/1.1\r\nX: " + std::string(9000, 'a')),
            "HTTP/1.1 431 Request Header Fields Too Large");
  const std::string m = http::respond(http::parse_request("GET /metrics HTTP/1.1\r\n\r\n"), h);
  EXPECT_NE(m.find("\r\nContent-Type: text/plain; version=0.0.4; charset=utf-8\r\n"),
            std::string::npos);
  EXPECT_NE(m.find("\r\nContent-Length: 25\r\n"), std::string::npos) << m;
  EXPECT_NE(m.find("\r\nConnection: close\r\n"), std::string::npos);
  EXPECT_TRUE(m.ends_with("\r\n\r\n# TYPE vw_x gauge\nvw_x 1\n"));
}

// ---- a plain POSIX HTTP client, bounded in time ----

int connect_loopback(std::uint16_t port) {
  const int fd = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
  if (fd < 0) return -1;
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_port = htons(port);
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  timeval tv{2, 0};
  setsockopt(fd, SOL_SOCKET, SO_SNDTIMEO, &tv, sizeof tv);
  if (::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0) {
    ::close(fd);
    return -1;
  }
  return fd;
}

// Everything the peer sends until it closes (or the time is up).
std::string read_all(int fd, std::chrono::milliseconds timeout) {
  std::string out;
  const auto deadline = Clock::now() + timeout;
  char buf[4096];
  for (;;) {
    const auto left =
        std::chrono::duration_cast<std::chrono::milliseconds>(deadline - Clock::now()).count();
    if (left <= 0) break;
    pollfd p{fd, POLLIN, 0};
    if (::poll(&p, 1, static_cast<int>(left)) <= 0) break;
    const ssize_t n = ::recv(fd, buf, sizeof buf, 0);
    if (n <= 0) break;
    out.append(buf, static_cast<std::size_t>(n));
  }
  return out;
}

struct HttpReply {
  int status = 0;  // 0: no response (refused, reset or timed out)
  std::map<std::string, std::string> headers;
  std::string body;
};

HttpReply parse_reply(const std::string& raw) {
  HttpReply r;
  const auto head_end = raw.find("\r\n\r\n");
  if (head_end == std::string::npos || !raw.starts_with("HTTP/1.1 ")) return r;
  r.status = std::atoi(raw.c_str() + 9);
  std::size_t pos = raw.find("\r\n") + 2;
  while (pos < head_end) {
    const auto eol = raw.find("\r\n", pos);
    const std::string line = raw.substr(pos, eol - pos);
    const auto colon = line.find(':');
    if (colon != std::string::npos) {
      std::string v = line.substr(colon + 1);
      while (!v.empty() && v.front() == ' ') v.erase(0, 1);
      r.headers[line.substr(0, colon)] = v;
    }
    pos = eol + 2;
  }
  r.body = raw.substr(head_end + 4);
  return r;
}

HttpReply http_raw(std::uint16_t port, const std::string& request,
                   std::chrono::milliseconds timeout = std::chrono::milliseconds(3000)) {
  const int fd = connect_loopback(port);
  if (fd < 0) return {};
  ::send(fd, request.data(), request.size(), MSG_NOSIGNAL);
  const std::string raw = read_all(fd, timeout);
  ::close(fd);
  return parse_reply(raw);
}

HttpReply http_get(std::uint16_t port, const std::string& path) {
  return http_raw(port,
                  "GET " + path + " HTTP/1.1\r\nHost: 127.0.0.1\r\nUser-Agent: vw-test\r\n\r\n");
}

std::unique_ptr<server::Server> start_with_http() {
  server::ServerConfig config;
  config.http_port = 0;  // ephemeral
  auto s = start_server(config);
  if (s) {
    EXPECT_NE(s->http_port(), 0);
  }
  return s;
}

// /healthz answers 200 once the tick loop runs (start() returns before that).
bool wait_healthy(std::uint16_t port) {
  const auto deadline = Clock::now() + std::chrono::seconds(5);
  while (Clock::now() < deadline) {
    if (http_get(port, "/healthz").status == 200) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  return false;
}

void play(std::vector<TestClient*> clients, std::chrono::milliseconds d) {
  const auto deadline = Clock::now() + d;
  while (Clock::now() < deadline) {
    for (TestClient* c : clients) {
      const auto p = server::spawn_poses(c->spawn());
      c->send_input(p.head, p.left, p.right);
      c->poll(std::chrono::milliseconds(10));
    }
  }
}

TEST(MetricsHttp, ServesHealthAndMetricsOverLoopback) {
  auto server = start_with_http();
  ASSERT_TRUE(server);
  const std::uint16_t port = server->http_port();
  ASSERT_TRUE(wait_healthy(port));
  HttpReply health = http_get(port, "/healthz");
  EXPECT_EQ(health.body, "ok\n");
  EXPECT_EQ(health.headers["Connection"], "close");

  HttpReply first = http_get(port, "/metrics");
  ASSERT_EQ(first.status, 200);
  EXPECT_EQ(first.headers["Content-Type"], "text/plain; version=0.0.4; charset=utf-8");
  EXPECT_EQ(first.headers["Content-Length"], std::to_string(first.body.size()));
  const Exposition before = must_parse(first.body);
  EXPECT_EQ(before.at("vw_clients"), 0);

  TestClient a(server->tcp_port()), b(server->tcp_port());
  ASSERT_TRUE(a.join("a"));
  ASSERT_TRUE(b.join("b"));
  play({&a, &b}, std::chrono::milliseconds(1000));

  const HttpReply second = http_get(port, "/metrics");
  ASSERT_EQ(second.status, 200);
  const Exposition after = must_parse(second.body);
  EXPECT_EQ(after.at("vw_joins_total") - before.at("vw_joins_total"), 2);
  EXPECT_EQ(after.at("vw_clients"), 2);
  EXPECT_EQ(after.at("vw_connections"), 2);
  EXPECT_GT(after.at("vw_bytes_in_total"), before.at("vw_bytes_in_total"));
  EXPECT_GT(after.at("vw_bytes_out_total"), before.at("vw_bytes_out_total"));
  EXPECT_GT(after.at("vw_datagrams_in_total"), before.at("vw_datagrams_in_total") + 50);
  EXPECT_GT(after.at("vw_datagrams_out_total"), before.at("vw_datagrams_out_total") + 50);
  EXPECT_GT(after.at("vw_inputs_total"), 50);
  EXPECT_GT(after.at("vw_steps_total"), before.at("vw_steps_total") + 30);
  EXPECT_GT(after.at("vw_tick_seconds_count"), before.at("vw_tick_seconds_count") + 30);
  EXPECT_GT(after.at("vw_snapshot_parts_total"), before.at("vw_snapshot_parts_total"));
  EXPECT_EQ(after.total("vw_drops_total"), 0);
  EXPECT_GE(after.at("vw_http_requests_total"), 2);  // /healthz and the first /metrics
  // HTTP traffic is not game traffic: a /metrics response adds nothing to bytes_out.
  EXPECT_GT(a.snapshots_completed(), 20u);
}

TEST(MetricsHttp, BadRequestsGetErrorsAndTheGameGoesOn) {
  auto server = start_with_http();
  ASSERT_TRUE(server);
  const std::uint16_t port = server->http_port();
  ASSERT_TRUE(wait_healthy(port));
  TestClient c(server->tcp_port());
  ASSERT_TRUE(c.join("player"));
  c.poll(std::chrono::milliseconds(100));

  EXPECT_EQ(http_raw(port, "HELLO THERE\r\n\r\n").status, 400);
  EXPECT_EQ(
      http_raw(port, std::string("\x16\x03\x01\x00\xa5\x01\x00\x00\xa1\x03\x03\n", 13)).status,
      400);
  EXPECT_EQ(http_get(port, "/nope").status, 404);
  EXPECT_EQ(http_get(port, "/").status, 404);
  EXPECT_EQ(http_raw(port, "POST /metrics HTTP/1.1\r\nContent-Length: 3\r\n\r\nabc").status, 405);
  // An oversize head: 4xx, not a crash, even if the client keeps sending.
  const std::string huge = "GET /metrics HTTP/1.1\r\nX-Big: " + std::string(64 * 1024, 'x');
  const HttpReply big = http_raw(port, huge);
  EXPECT_GE(big.status, 400);
  EXPECT_LT(big.status, 500);
  // Half a request, then silence: the game is not held up meanwhile.
  const int idle = connect_loopback(port);
  ASSERT_GE(idle, 0);
  ::send(idle, "GET /metr", 9, MSG_NOSIGNAL);

  const auto before = c.snapshots_completed();
  play({&c}, std::chrono::milliseconds(500));
  EXPECT_GT(c.snapshots_completed(), before + 10);
  EXPECT_FALSE(c.closed());
  EXPECT_EQ(http_get(port, "/healthz").status, 200);
  const Exposition e = must_parse(http_get(port, "/metrics").body);
  EXPECT_EQ(e.at("vw_clients"), 1);
  ::close(idle);
}

TEST(MetricsHttp, IdleConnectionsAreCappedAndTimedOut) {
  auto server = start_with_http();
  ASSERT_TRUE(server);
  const std::uint16_t port = server->http_port();
  ASSERT_TRUE(wait_healthy(port));
  TestClient c(server->tcp_port());
  ASSERT_TRUE(c.join("player"));
  // More idle connections than the cap: the oldest ones are closed for the newcomers, unanswered.
  std::vector<int> idle;
  for (std::size_t i = 0; i < server::http::kMaxConnections + 4; ++i) {
    const int fd = connect_loopback(port);
    ASSERT_GE(fd, 0);
    idle.push_back(fd);
  }
  const auto before = c.snapshots_completed();
  play({&c}, std::chrono::milliseconds(300));
  EXPECT_GT(c.snapshots_completed(), before + 5) << "the game goes on";
  std::vector<std::size_t> closed;
  for (std::size_t i = 0; i < idle.size(); ++i) {
    pollfd p{idle[i], POLLIN, 0};
    char ch;
    if (::poll(&p, 1, 0) > 0 && ::recv(idle[i], &ch, 1, MSG_DONTWAIT) <= 0) closed.push_back(i);
  }
  EXPECT_EQ(closed, (std::vector<std::size_t>{0, 1, 2, 3}));
  // The rest are closed by the request-head deadline.
  const auto t0 = Clock::now();
  const std::string got = read_all(idle[4], std::chrono::milliseconds(7000));
  const double waited = std::chrono::duration<double>(Clock::now() - t0).count();
  EXPECT_TRUE(got.empty());
  EXPECT_LT(waited, server::http::kHeaderTimeoutSeconds + 1.0);
  for (int fd : idle) ::close(fd);
  EXPECT_TRUE(wait_healthy(port));
  EXPECT_FALSE(c.closed());
}

TEST(MetricsHttp, OffUnlessAsked) {
  auto server = start_server();
  ASSERT_TRUE(server);
  EXPECT_EQ(server->http_port(), 0);
}

TEST(MetricsHttp, HealthzFailsAfterStop) {
  auto server = start_with_http();
  ASSERT_TRUE(server);
  const std::uint16_t port = server->http_port();
  ASSERT_TRUE(wait_healthy(port));
  server->stop();
  const HttpReply r = http_get(port, "/healthz");
  EXPECT_TRUE(r.status == 0 || r.status == 503) << r.status;
}

// The binary: --http-port is bound on the server's address and logged.
TEST(MetricsHttp, VwserverLogsAndServesTheHttpPort) {
  // A port that was free a moment ago.
  const int probe = ::socket(AF_INET, SOCK_STREAM, 0);
  ASSERT_GE(probe, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  ASSERT_EQ(::bind(probe, reinterpret_cast<sockaddr*>(&a), sizeof a), 0);
  socklen_t len = sizeof a;
  ASSERT_EQ(::getsockname(probe, reinterpret_cast<sockaddr*>(&a), &len), 0);
  const std::uint16_t port = ntohs(a.sin_port);
  ::close(probe);

  vwtest::ServerProcess server;
  ASSERT_TRUE(server.start({"--tcp-port", "0", "--udp-port", "0", "--stats-interval", "0",
                            "--http-port", std::to_string(port), "--no-db"}));
  const auto m = server.wait_line(std::regex(R"(HTTP 127\.0\.0\.1:(\d+))"), 15s);
  EXPECT_TRUE(m) << server.text;
  if (m) {
    EXPECT_EQ(std::stoi((*m)[1].str()), port);
    EXPECT_TRUE(wait_healthy(port));
    const HttpReply r = http_get(port, "/metrics");
    EXPECT_EQ(r.status, 200);
    must_parse(r.body);
  }
  // SIGTERM, then at most 10 s for it to exit (then the destructor kills it).
  ::kill(server.pid, SIGTERM);
  EXPECT_EQ(server.wait_exit(10s), 0);
}

}  // namespace
