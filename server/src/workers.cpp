// The tick's worker pool (workers.hpp).
#include "vw/server/workers.hpp"

#include <sched.h>

#include <algorithm>

namespace vw::server {

WorkerPool::WorkerPool(std::size_t threads) {
  for (std::size_t i = 1; i < std::max<std::size_t>(1, threads); ++i) {
    workers_.emplace_back([this] { work(); });
  }
}

WorkerPool::~WorkerPool() {
  {
    std::lock_guard lock(mutex_);
    stop_ = true;
  }
  wake_.notify_all();
  for (std::thread& t : workers_) t.join();
}

void WorkerPool::take_tasks() {
  std::unique_lock lock(mutex_);
  while (next_ < count_) {
    const std::size_t begin = next_, end = std::min(count_, next_ + chunk_);
    next_ = end;
    lock.unlock();
    for (std::size_t i = begin; i < end; ++i) (*task_)(i);
    lock.lock();
    finished_ += end - begin;
  }
  if (finished_ == count_) done_.notify_all();
}

void WorkerPool::work() {
  std::uint64_t seen = 0;
  std::unique_lock lock(mutex_);
  for (;;) {
    wake_.wait(lock, [&] { return stop_ || generation_ != seen; });
    if (stop_) return;
    seen = generation_;
    ++busy_;
    lock.unlock();
    take_tasks();
    lock.lock();
    if (--busy_ == 0) done_.notify_all();
  }
}

void WorkerPool::run(std::size_t count, const std::function<void(std::size_t)>& task) {
  if (count == 0) return;
  if (workers_.empty()) {
    for (std::size_t i = 0; i < count; ++i) task(i);
    return;
  }
  {
    std::lock_guard lock(mutex_);
    task_ = &task;
    count_ = count;
    next_ = finished_ = 0;
    // Small chunks balance the load; not so small that the lock is taken per client.
    chunk_ = std::max<std::size_t>(1, count / (threads() * 8));
    ++generation_;
  }
  wake_.notify_all();
  take_tasks();
  std::unique_lock lock(mutex_);
  // Every task done, and no worker still inside take_tasks() (it reads count_ and task_).
  done_.wait(lock, [&] { return finished_ == count_ && busy_ == 0; });
  task_ = nullptr;
  count_ = 0;
}

void WorkerPool::parallel_for(std::size_t count, std::size_t chunk,
                              const std::function<void(std::size_t, std::size_t)>& task) {
  const std::size_t step = std::max<std::size_t>(1, chunk);
  run((count + step - 1) / step,
      [&](std::size_t i) { task(i * step, std::min(count, (i + 1) * step)); });
}

// The cores this process may run on (taskset, cgroup cpusets), not the machine's: a server pinned
// to one core with two workers would only switch between them.
std::size_t default_threads() {
  cpu_set_t set;
  CPU_ZERO(&set);
  if (sched_getaffinity(0, sizeof set, &set) == 0) {
    return std::max(1, CPU_COUNT(&set));
  }
  return std::max(1u, std::thread::hardware_concurrency());
}

}  // namespace vw::server
