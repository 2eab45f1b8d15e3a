#pragma once
// The client's own matrices: a display description -> Frustum -> the book's chain (3.41),
// (3.51) for a head pose. Thin wrappers over vw/geometry/viewing.hpp so the client has one place
// for T_eye, T_can, T_vp, T_left, T_right in the book's, OpenGL's or Vulkan's convention.

#include <array>
#include <optional>

#include "vw/geometry/pose.hpp"
#include "vw/geometry/types.hpp"
#include "vw/geometry/viewing.hpp"

namespace vw::client {

// One eye's display. Give exactly one of fov_y (symmetric, aspect = width / height) and
// fov_angles (OpenXR XrFovf order: left, right, up, down; left and down negative). Radians.
struct DisplayConfig {
  int width = 1280, height = 720;  // pixels of one eye's image
  std::optional<float> fov_y;
  std::optional<std::array<float, 4>> fov_angles;
  float near_dist = 0.05f, far_dist = 200.0f;  // positive distances in front of the eye
  float ipd = kDefaultIpd;                     // metres between the eyes (t in (3.50))
};

Result<Frustum> frustum_of(const DisplayConfig& display);

// Which chain: the cyclopean (3.41) or an eye's (3.51) with T_left / T_right.
enum class Eye { Cyclopean, Left, Right };

// Everything the chain needs for one head pose: what the renderer consumes.
struct Viewer {
  Pose head;  // the cyclopean eye's pose in the world (R_eye and e of (3.35), (3.36))
  Frustum frustum{};
  int width = 0, height = 0;  // one eye's image
  float ipd = kDefaultIpd;

  ViewChain chain(Convention c = Convention::Book) const {
    return view_chain(head, frustum, width, height, ipd, c);
  }
};

Result<Viewer> make_viewer(const DisplayConfig& display, const Pose& head);
Result<ViewChain> view_chain_for(const DisplayConfig& display, const Pose& head,
                                 Convention c = Convention::Book);

// T_vp T_can T_eye (cyclopean) or T_vp T_can T_left|right T_eye: apply to world points.
inline Mat4 eye_chain(const ViewChain& v, Eye eye) {
  switch (eye) {
    case Eye::Left:
      return v.left_chain();
    case Eye::Right:
      return v.right_chain();
    case Eye::Cyclopean:
      break;
  }
  return v.cyclopean_chain();
}

}  // namespace vw::client
