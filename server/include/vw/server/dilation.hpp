#pragma once
// Time dilation (EVE Online's model): when the ticks cannot keep up, the world's time slows
// uniformly instead of the server collapsing. Every pump still runs one fixed step (dt
// unchanged, so the simulation is the same), but pumps are spaced period / factor apart: at
// factor 0.5 a second of world time takes two seconds. No client is dropped and every client
// still gets every tick's snapshot; each snapshot tells the factor (Snapshot.time_dilation).
// Pure: the pump passes in how long each pump took.

#include <cstddef>

namespace vw::server {

struct DilationConfig {
  bool enabled = true;
  double min_factor = 0.1;  // the world never runs slower than this
  // Dilation starts only while the average step costs more than a period: a spike (a pump
  // descheduled on a busy machine) is caught up with steps, as before; a lasting overload is
  // not. Then the dilated period is this much busy.
  double target_load = 0.9;
  double smoothing = 0.05;  // weight of the newest pump in the moving average of its cost
  double recover = 0.02;    // the factor rises at most this much per pump (drops at once)
};

class TimeDilation {
 public:
  explicit TimeDilation(DilationConfig config = {}) : cfg_(config) {}
  // One pump of one step took `busy` seconds; the tick period is `period`. Returns the factor
  // for the next pump, in [min_factor, 1].
  double observe(double busy, double period);
  double factor() const { return factor_; }
  // The wall time between pumps at the current factor.
  double dilated_period(double period) const { return period / factor_; }

 private:
  DilationConfig cfg_;
  double busy_avg_ = -1;
  double factor_ = 1;
};

}  // namespace vw::server
