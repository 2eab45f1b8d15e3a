#include "vw/client/view.hpp"

#include <cmath>
#include <string>

namespace vw::client {

Result<Frustum> frustum_of(const DisplayConfig& d) {
  if (d.width <= 0 || d.height <= 0) {
    return fail("display: width and height must be positive pixel counts (got " +
                std::to_string(d.width) + " x " + std::to_string(d.height) + ")");
  }
  if (d.fov_y.has_value() == d.fov_angles.has_value()) {
    return fail(
        "display: give exactly one of fov_y (symmetric) and fov_angles (left, right, up, "
        "down)");
  }
  if (!std::isfinite(d.ipd) || d.ipd < 0) {
    return fail("display: ipd must be a non-negative distance in metres");
  }
  Result<Frustum> fr =
      d.fov_y
          ? symmetric_frustum(*d.fov_y, static_cast<float>(d.width) / static_cast<float>(d.height),
                              d.near_dist, d.far_dist)
          : asymmetric_frustum((*d.fov_angles)[0], (*d.fov_angles)[1], (*d.fov_angles)[2],
                               (*d.fov_angles)[3], d.near_dist, d.far_dist);
  if (!fr) return fail("display: " + fr.error().message);
  return fr;
}

Result<Viewer> make_viewer(const DisplayConfig& d, const Pose& head) {
  auto fr = frustum_of(d);
  if (!fr) return std::unexpected(fr.error());
  return Viewer{head, *fr, d.width, d.height, d.ipd};
}

Result<ViewChain> view_chain_for(const DisplayConfig& d, const Pose& head, Convention c) {
  auto v = make_viewer(d, head);
  if (!v) return std::unexpected(v.error());
  return v->chain(c);
}

}  // namespace vw::client
