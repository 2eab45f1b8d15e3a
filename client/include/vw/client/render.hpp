#pragma once
// A small software renderer over the book's chain, for thin clients, bots and tests: every
// vertex goes through T = T_vp T_can T_eye T_rb (3.41), or T_vp T_can T_left|right T_eye T_rb
// (3.51) per eye, taken from vw::view_chain in Convention::Book. Triangles are clipped in
// homogeneous space before the division (near, far, and a guard band around the screen),
// rasterised with a depth buffer and flat-shaded by a Lambert term from a fixed world light.
//
//   vw::client::DisplayConfig display;  // 1280 x 720 per eye
//   display.fov_y = 1.2f;
//   auto viewer = vw::client::make_viewer(display, head);
//   vw::client::Drawable d{&mesh, pose, {200, 30, 30, 255}};
//   vw::client::Image img = vw::client::render({&d, 1}, *viewer);
//   vw::client::write_png("/tmp/view.png", img);

#include <cstddef>
#include <cstdint>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "vw/client/view.hpp"
#include "vw/geometry/mesh.hpp"
#include "vw/geometry/pose.hpp"
#include "vw/geometry/types.hpp"

namespace vw::client {

struct Rgba8 {
  std::uint8_t r = 0, g = 0, b = 0, a = 255;
  bool operator==(const Rgba8&) const = default;
};

// A model placed in the world: its mesh in the model frame, T_rb as a pose, a flat colour.
// The mesh is borrowed and must outlive the render call.
struct Drawable {
  const Mesh* mesh = nullptr;
  Pose pose;
  Rgba8 colour{200, 200, 200, 255};
};

struct RenderOptions {
  Rgba8 background{135, 206, 235, 255};  // sky blue
  Vec3 to_light{0.3f, 1.0f, 0.5f};       // world direction towards the light; normalised inside
  float ambient = 0.35f;                 // shade of a face turned away from the light
  bool cull_back_faces = true;           // meshes are counter-clockwise seen from outside
  bool stereo = false;                   // left and right eye side by side, each width x height
};

// RGBA8, rows stored top to bottom as in a PNG. The book's T_vp (3.49) puts pixel (0, 0) at the
// lower left: at_book() reads in those coordinates.
struct Image {
  int width = 0, height = 0;
  std::vector<std::uint8_t> rgba;

  Image() = default;
  Image(int w, int h, Rgba8 fill);
  Rgba8 at(int col, int row_from_top) const;
  Rgba8 at_book(int x, int y) const { return at(x, height - 1 - y); }
  void set(int col, int row_from_top, Rgba8 c);
};

struct RenderStats {
  std::size_t triangles = 0;   // submitted, per eye
  std::size_t culled = 0;      // back faces, or wholly outside one clip plane
  std::size_t clipped = 0;     // crossed a clip plane and were cut
  std::size_t rasterised = 0;  // triangles handed to the rasteriser (after clipping)
  std::size_t pixels = 0;      // depth-test passes
};

// Mono: width x height. Stereo: (2 width) x height, left eye in the left half.
Image render(std::span<const Drawable> drawables, const Viewer& viewer,
             const RenderOptions& options = {}, RenderStats* stats = nullptr);

// The colour a face of world normal n gets: colour * (ambient + (1 - ambient) max(0, n . L)).
Rgba8 shade(Rgba8 colour, const Vec3& world_normal, const RenderOptions& options = {});

// Where the chain puts a world point in one eye's image: (x, y) in the book's pixel coordinates
// (lower-left origin, centres on integers) and the depth after division (near +1, far -1).
// Empty when the point is not in front of the near plane. For a stereo image, the right eye's
// column in the combined image is x + viewer.width.
std::optional<Vec3> pixel_of(const Viewer& viewer, const Vec3& world_point,
                             Eye eye = Eye::Cyclopean);

// PNG through stb_image_write; the error names the path.
Result<void> write_png(const std::string& path, const Image& image);

}  // namespace vw::client
