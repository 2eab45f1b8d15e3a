#pragma once
// A real nats-server with JetStream on loopback for the region tests: `-p -1` lets it pick a free
// port (read back from its log), the JetStream store is a fresh temp directory, and it is stopped
// by its PID. Tests call VW_REQUIRE_NATS(nats) and are skipped, loudly, when nats-server is absent.
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <optional>
#include <regex>
#include <string>
#include <vector>

#include <gtest/gtest.h>

extern char** environ;

namespace vwtest {

// nats-server on PATH, else where Debian puts it (/usr/sbin is not on every user's PATH).
inline std::optional<std::string> find_nats_server() {
  std::vector<std::string> dirs;
  if (const char* path = std::getenv("PATH")) {
    std::string p = path;
    for (std::size_t start = 0; start <= p.size();) {
      const std::size_t end = p.find(':', start);
      dirs.push_back(p.substr(start, end == std::string::npos ? std::string::npos : end - start));
      if (end == std::string::npos) break;
      start = end + 1;
    }
  }
  dirs.push_back("/usr/sbin");
  for (const auto& d : dirs) {
    const std::string candidate = d + "/nats-server";
    if (!d.empty() && ::access(candidate.c_str(), X_OK) == 0) return candidate;
  }
  return std::nullopt;
}

class NatsServer {
 public:
  NatsServer() = default;
  NatsServer(const NatsServer&) = delete;
  NatsServer& operator=(const NatsServer&) = delete;
  ~NatsServer() {
    stop();
    std::error_code ec;
    if (!store_.empty()) std::filesystem::remove_all(store_, ec);
  }

  // Starts it and waits (bounded) for "Listening for client connections on 127.0.0.1:PORT".
  // `port` > 0 reuses a port (a restart); 0 lets the server pick. Empty error: running.
  std::string start(int port = 0) {
    const auto binary = find_nats_server();
    if (!binary) return "nats-server not found on PATH or in /usr/sbin";
    if (store_.empty()) {
      char dir[] = "/tmp/vw-nats-XXXXXX";
      if (::mkdtemp(dir) == nullptr) return "mkdtemp failed";
      store_ = dir;
    }
    int fds[2];
    if (::pipe(fds) != 0) return "pipe failed";
    posix_spawn_file_actions_t fa;
    posix_spawn_file_actions_init(&fa);
    posix_spawn_file_actions_adddup2(&fa, fds[1], 1);
    posix_spawn_file_actions_adddup2(&fa, fds[1], 2);
    posix_spawn_file_actions_addclose(&fa, fds[0]);
    std::vector<std::string> args = {*binary,     "-js", "-a",
                                     "127.0.0.1", "-p",  port > 0 ? std::to_string(port) : "-1",
                                     "-sd",       store_};
    args.insert(args.end(), auth_.begin(), auth_.end());
    std::vector<char*> argv;
    for (auto& a : args) argv.push_back(a.data());
    argv.push_back(nullptr);
    const int rc = posix_spawn(&pid_, binary->c_str(), &fa, nullptr, argv.data(), environ);
    posix_spawn_file_actions_destroy(&fa);
    ::close(fds[1]);
    if (rc != 0) {
      ::close(fds[0]);
      pid_ = -1;
      return "cannot start " + *binary;
    }
    out_ = fds[0];
    ::fcntl(out_, F_SETFL, O_NONBLOCK);
    const std::regex ready(R"(Listening for client connections on 127\.0\.0\.1:(\d+))");
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(10);
    while (std::chrono::steady_clock::now() < deadline) {
      pollfd p{out_, POLLIN, 0};
      if (::poll(&p, 1, 20) > 0) {
        char buf[4096];
        const ssize_t n = ::read(out_, buf, sizeof buf);
        if (n > 0) log_.append(buf, static_cast<std::size_t>(n));
      }
      std::smatch m;
      if (std::regex_search(log_, m, ready) && log_.find("Server is ready") != std::string::npos) {
        port_ = std::stoi(m[1].str());
        return {};
      }
    }
    stop();
    return "nats-server did not report ready within 10 s; its log:\n" + log_;
  }

  // SIGKILL by PID (a crash), then reaps it; the store stays for a restart.
  void stop() {
    if (pid_ > 0) {
      ::kill(pid_, SIGKILL);
      ::waitpid(pid_, nullptr, 0);
      pid_ = -1;
    }
    if (out_ >= 0) {
      ::close(out_);
      out_ = -1;
    }
  }

  // Before start(): clients must give this user and password (nats-server --user U --pass P).
  void require_user(const std::string& user, const std::string& password) {
    auth_ = {"--user", user, "--pass", password};
  }
  int port() const { return port_; }
  std::string url() const { return "nats://127.0.0.1:" + std::to_string(port_); }
  const std::string& log() const { return log_; }
  // The URL with a user and password in it (nats://U:P@127.0.0.1:PORT).
  std::string url_with(const std::string& user, const std::string& password) const {
    return "nats://" + user + ":" + password + "@127.0.0.1:" + std::to_string(port_);
  }

 private:
  pid_t pid_ = -1;
  int out_ = -1;
  int port_ = 0;
  std::string store_;
  std::string log_;
  std::vector<std::string> auth_;
};

}  // namespace vwtest

// Starts `nats` or skips the test, saying why, where it shows in every run.
#define VW_REQUIRE_NATS(nats)                                                                    \
  do {                                                                                           \
    if (!::vwtest::find_nats_server()) {                                                         \
      GTEST_SKIP() << "SKIPPED: nats-server is not installed (scripts/install-deps.sh installs " \
                      "nats-server and libnats-dev)";                                            \
    }                                                                                            \
    const std::string vw_nats_error = (nats).start();                                            \
    ASSERT_TRUE(vw_nats_error.empty()) << vw_nats_error;                                         \
  } while (false)
