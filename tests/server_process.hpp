#pragma once
// The real vwserver binary (VWSERVER_PATH) as a child process: its output read through a pipe,
// waited for by regex, stopped by signal or SIGKILL. Every wait is bounded; the destructor
// kills whatever still runs.
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <optional>
#include <regex>
#include <string>
#include <vector>

extern char** environ;

namespace vwtest {

struct ServerProcess {
  pid_t pid = -1;
  int out = -1;  // its stdout (and stderr, when merged)
  std::string text;
  std::chrono::steady_clock::time_point started;

  bool start(const std::vector<std::string>& args, bool merge_stderr = false) {
    int fds[2];
    if (pipe(fds) != 0) return false;
    posix_spawn_file_actions_t fa;
    posix_spawn_file_actions_init(&fa);
    posix_spawn_file_actions_adddup2(&fa, fds[1], 1);
    if (merge_stderr) posix_spawn_file_actions_adddup2(&fa, fds[1], 2);
    posix_spawn_file_actions_addclose(&fa, fds[0]);
    std::vector<char*> argv;
    std::string path = VWSERVER_PATH;
    argv.push_back(path.data());
    std::vector<std::string> copy = args;
    for (auto& a : copy) argv.push_back(a.data());
    argv.push_back(nullptr);
    started = std::chrono::steady_clock::now();
    const int rc = posix_spawn(&pid, path.c_str(), &fa, nullptr, argv.data(), environ);
    posix_spawn_file_actions_destroy(&fa);
    close(fds[1]);
    out = fds[0];
    fcntl(out, F_SETFL, O_NONBLOCK);
    return rc == 0;
  }
  // Reads the output until `re` matches (or the time is up).
  std::optional<std::smatch> wait_line(const std::regex& re, std::chrono::milliseconds timeout) {
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    while (std::chrono::steady_clock::now() < deadline) {
      read_some(20);
      std::smatch m;
      if (std::regex_search(text, m, re)) return m;
    }
    return std::nullopt;
  }
  void read_some(int ms) {
    pollfd p{out, POLLIN, 0};
    if (::poll(&p, 1, ms) > 0) {
      char buf[4096];
      const ssize_t n = read(out, buf, sizeof buf);
      if (n > 0) text.append(buf, static_cast<std::size_t>(n));
    }
  }
  void kill9() {
    if (pid > 0) {
      kill(pid, SIGKILL);
      waitpid(pid, nullptr, 0);
      pid = -1;
    }
  }
  // The exit status, or -1 if it did not exit in time.
  int wait_exit(std::chrono::milliseconds timeout) {
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    while (std::chrono::steady_clock::now() < deadline) {
      int status = 0;
      if (waitpid(pid, &status, WNOHANG) == pid) {
        pid = -1;
        return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
      }
      read_some(20);
    }
    return -1;
  }
  ~ServerProcess() {
    kill9();
    if (out >= 0) close(out);
  }
};

}  // namespace vwtest
