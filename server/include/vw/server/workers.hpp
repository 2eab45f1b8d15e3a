#pragma once
// A small pool of worker threads for the tick's per-client work (interest and encoding). The
// tick thread hands it a count of independent tasks and takes part itself; run() returns once
// every task is done. Tasks write only their own outputs, so what they produce does not depend
// on the number of threads or on which thread ran which task.

#include <condition_variable>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <mutex>
#include <thread>
#include <vector>

#include "vw/world/jobs.hpp"

namespace vw::server {

// Also the rigid-body step's job runner (World::set_jobs): its parallel phases run here.
class WorkerPool final : public sim::JobRunner {
 public:
  // `threads` counts the calling thread: 1 runs everything on it, with no thread started.
  explicit WorkerPool(std::size_t threads);
  ~WorkerPool() override;
  WorkerPool(const WorkerPool&) = delete;
  WorkerPool& operator=(const WorkerPool&) = delete;

  std::size_t threads() const override { return workers_.size() + 1; }
  // task(i) for every i in [0, count), spread over the threads in chunks.
  void run(std::size_t count, const std::function<void(std::size_t)>& task);
  void parallel_for(std::size_t count, std::size_t chunk,
                    const std::function<void(std::size_t, std::size_t)>& task) override;

 private:
  void work();
  void take_tasks();
  std::vector<std::thread> workers_;
  std::mutex mutex_;
  std::condition_variable wake_, done_;
  const std::function<void(std::size_t)>* task_ = nullptr;
  std::size_t count_ = 0, next_ = 0, chunk_ = 1, finished_ = 0, busy_ = 0;
  std::uint64_t generation_ = 0;
  bool stop_ = false;
};

// The machine's cores (at least 1): the default of --threads.
std::size_t default_threads();

}  // namespace vw::server
