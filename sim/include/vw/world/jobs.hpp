#pragma once
// The job interface the rigid-body step runs its parallel phases through. sim/ owns no
// threads: the caller (the server's WorkerPool, vwsim's pool) implements this and hands it to
// World::set_jobs. The step splits its work into tasks that write only their own outputs and
// merges them in task order, so the result does not depend on the number of threads.

#include <cstddef>
#include <functional>

namespace vw::sim {

class JobRunner {
 public:
  virtual ~JobRunner() = default;
  // Threads that run tasks, the caller's included (1: everything on the caller).
  virtual std::size_t threads() const = 0;
  // task(begin, end) over [0, count) in ranges of `chunk` (the last may be shorter), spread
  // over the threads; returns once every range is done.
  virtual void parallel_for(std::size_t count, std::size_t chunk,
                            const std::function<void(std::size_t, std::size_t)>& task) = 0;
};

}  // namespace vw::sim
