// Time dilation (dilation.hpp).
#include "vw/server/dilation.hpp"

#include <algorithm>

namespace vw::server {

double TimeDilation::observe(double busy, double period) {
  if (!cfg_.enabled || period <= 0 || busy < 0) return factor_ = 1;
  busy_avg_ = busy_avg_ < 0 ? busy : busy_avg_ + cfg_.smoothing * (busy - busy_avg_);
  // Overloaded: the factor at which a pump of the average cost fills target_load of the dilated
  // period.
  const double fits = busy_avg_ > period
                          ? std::clamp(cfg_.target_load * period / busy_avg_, cfg_.min_factor, 1.0)
                          : 1.0;
  factor_ = fits < factor_ ? fits : std::min(fits, factor_ + cfg_.recover);
  return factor_;
}

}  // namespace vw::server
