// The client's software renderer against the book's chain: a known world built here (no Embree).
#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <iostream>
#include <vector>

#include <gtest/gtest.h>

#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wconversion"
#pragma GCC diagnostic ignored "-Wsign-conversion"
#pragma GCC diagnostic ignored "-Wshadow"
#pragma GCC diagnostic ignored "-Wpedantic"
#pragma GCC diagnostic ignored "-Wmissing-field-initializers"
#pragma GCC diagnostic ignored "-Wunused-function"
#define STB_IMAGE_IMPLEMENTATION
#include <stb_image.h>
#pragma GCC diagnostic pop

#include "vw/client/render.hpp"
#include "vw/client/view.hpp"
#include "vw/geometry/primitives.hpp"
#include "vw/geometry/quaternion.hpp"
#include "vw/geometry/viewing.hpp"

namespace {

using vw::Pose;
using vw::Vec3;
using vw::client::Drawable;
using vw::client::Eye;
using vw::client::Image;
using vw::client::RenderOptions;
using vw::client::Rgba8;

constexpr Rgba8 kFloor{110, 160, 90, 255};
constexpr Rgba8 kWall{200, 190, 170, 255};
constexpr Rgba8 kRed{220, 20, 20, 255};
constexpr Rgba8 kBlue{30, 40, 220, 255};
const Vec3 kBoxCentre{0, 1, 0};

// A room: floor at y = 0 (20 m square, reaching behind the eye), four walls 3 m high 10 m out,
// and a red box at the look-at target.
struct World {
  vw::Mesh floor = *vw::primitives::plane(20, 20, 4);
  vw::Mesh wall_x = *vw::primitives::box({10, 1.5f, 0.1f});
  vw::Mesh wall_z = *vw::primitives::box({0.1f, 1.5f, 10});
  vw::Mesh red_box = *vw::primitives::box({0.15f, 0.15f, 0.15f});
  vw::Mesh blue_box = *vw::primitives::box({0.1f, 0.1f, 0.1f});

  std::vector<Drawable> room() const {
    return {{&floor, Pose::identity(), kFloor},
            {&wall_x, Pose::translation({0, 1.5f, -10}), kWall},
            {&wall_x, Pose::translation({0, 1.5f, 10}), kWall},
            {&wall_z, Pose::translation({-10, 1.5f, 0}), kWall},
            {&wall_z, Pose::translation({10, 1.5f, 0}), kWall},
            {&red_box, Pose::translation(kBoxCentre), kRed}};
  }
};

vw::client::DisplayConfig display(int w = 640, int h = 360) {
  vw::client::DisplayConfig d;
  d.width = w, d.height = h, d.fov_y = vw::radians(60), d.near_dist = 0.1f, d.far_dist = 100.0f;
  return d;
}

vw::client::Viewer viewer_at(const Vec3& eye, const Vec3& target, int w = 640, int h = 360) {
  auto head = vw::look_at_pose(eye, target, {0, 1, 0});
  EXPECT_TRUE(head.has_value());
  auto v = vw::client::make_viewer(display(w, h), *head);
  EXPECT_TRUE(v.has_value()) << v.error().message;
  return *v;
}

vw::client::Viewer standard_viewer(int w = 640, int h = 360) {
  return viewer_at({0, 1.7f, 3}, {0, 1, 0}, w, h);
}

bool reddish(Rgba8 c) {
  return c.r > 60 && c.g < 20 && c.b < 20;
}

// Centroid column of the red pixels in columns [x0, x0 + w).
double red_centroid_x(const Image& img, int x0, int w) {
  double sum = 0;
  int count = 0;
  for (int row = 0; row < img.height; ++row)
    for (int x = x0; x < x0 + w; ++x)
      if (reddish(img.at(x, row))) sum += x - x0, ++count;
  EXPECT_GT(count, 20);
  return count > 0 ? sum / count : -1;
}

}  // namespace

TEST(ClientRenderView, DisplayConfigToFrustumAndChain) {
  vw::client::DisplayConfig d = display();
  auto fr = vw::client::frustum_of(d);
  ASSERT_TRUE(fr.has_value());
  const vw::Frustum want = *vw::symmetric_frustum(vw::radians(60), 640.0f / 360.0f, 0.1f, 100);
  EXPECT_FLOAT_EQ(fr->r, want.r);
  EXPECT_FLOAT_EQ(fr->t, want.t);
  EXPECT_FLOAT_EQ(fr->n, -0.1f);

  d.fov_angles = std::array<float, 4>{-0.8f, 0.7f, 0.6f, -0.9f};
  EXPECT_FALSE(vw::client::frustum_of(d).has_value());  // both given
  d.fov_y.reset();
  fr = vw::client::frustum_of(d);
  ASSERT_TRUE(fr.has_value());
  const vw::Frustum xr = *vw::asymmetric_frustum(-0.8f, 0.7f, 0.6f, -0.9f, 0.1f, 100);
  EXPECT_FLOAT_EQ(fr->l, xr.l);
  EXPECT_FLOAT_EQ(fr->b, xr.b);
  d.fov_angles.reset();
  EXPECT_FALSE(vw::client::frustum_of(d).has_value());  // neither
  d = display(0, 10);
  EXPECT_FALSE(vw::client::frustum_of(d).has_value());

  const Pose head = *vw::look_at_pose({1, 2, 3}, {0, 1, 0}, {0, 1, 0});
  for (auto c : {vw::Convention::Book, vw::Convention::OpenGL, vw::Convention::Vulkan}) {
    auto chain = vw::client::view_chain_for(display(), head, c);
    ASSERT_TRUE(chain.has_value());
    const vw::ViewChain ref = vw::view_chain(head, want, 640, 360, vw::kDefaultIpd, c);
    EXPECT_EQ(chain->left_chain(), ref.left_chain());
    EXPECT_EQ(vw::client::eye_chain(*chain, Eye::Right), ref.right_chain());
  }
}

TEST(ClientRender, FloorBelowSkyAboveBoxAtPredictedPixel) {
  const World w;
  const auto drawables = w.room();
  const auto v = standard_viewer();
  const RenderOptions opt;
  const Image img = vw::client::render(drawables, v, opt);
  ASSERT_EQ(img.width, 640);
  ASSERT_EQ(img.height, 360);
  const Rgba8 floor = vw::client::shade(kFloor, {0, 1, 0}, opt);
  for (int x : {0, 160, 320, 480, 639}) {
    EXPECT_EQ(img.at_book(x, 0), floor) << x;  // the floor reaches behind the eye: no gap
    EXPECT_EQ(img.at_book(x, 5), floor) << x;
  }
  for (int x : {200, 320, 440}) EXPECT_EQ(img.at_book(x, 355), opt.background) << x;
  // The row stored first is the top of the view.
  EXPECT_EQ(img.at(320, 0), opt.background);
  EXPECT_EQ(img.at(320, 359), floor);

  // The look-at target lands on the image centre, and the red box's front face is there.
  const auto px = vw::client::pixel_of(v, kBoxCentre);
  ASSERT_TRUE(px.has_value());
  EXPECT_NEAR(px->x, (640 - 1) / 2.0f, 1e-3);
  EXPECT_NEAR(px->y, (360 - 1) / 2.0f, 1e-3);
  EXPECT_GT(px->z, -1.0f);
  EXPECT_LT(px->z, 1.0f);
  const Rgba8 at_box = img.at_book(int(std::lround(px->x)), int(std::lround(px->y)));
  EXPECT_EQ(at_box, vw::client::shade(kRed, {0, 0, 1}, opt));
  // Every corner of the box's front face (z = +0.15) projects onto red pixels just inside it.
  for (float sx : {-1.0f, 1.0f})
    for (float sy : {-1.0f, 1.0f}) {
      const auto c = vw::client::pixel_of(v, kBoxCentre + Vec3{sx * 0.13f, sy * 0.13f, 0.15f});
      ASSERT_TRUE(c.has_value());
      EXPECT_TRUE(reddish(img.at_book(int(std::lround(c->x)), int(std::lround(c->y)))));
    }
  // The walls show on either side above the floor.
  const auto back_left = vw::client::pixel_of(v, {-6, 2.5f, -9.9f});
  ASSERT_TRUE(back_left.has_value());
  EXPECT_EQ(img.at_book(int(std::lround(back_left->x)), int(std::lround(back_left->y))),
            vw::client::shade(kWall, {0, 0, 1}, opt));
}

TEST(ClientRender, NearBoxHidesFarBoxInEitherOrder) {
  const World w;
  const auto v = standard_viewer();
  // Halfway along the ray from the eye to the red box's centre.
  const Vec3 mid = 0.5f * (Vec3{0, 1.7f, 3} + kBoxCentre);
  std::vector<Drawable> d = {{&w.red_box, Pose::translation(kBoxCentre), kRed},
                             {&w.blue_box, Pose::translation(mid), kBlue}};
  const auto px = *vw::client::pixel_of(v, kBoxCentre);
  const auto pm = *vw::client::pixel_of(v, mid);
  EXPECT_GT(pm.z, px.z);  // the book's depth: larger is nearer
  const Image a = vw::client::render(d, v);
  std::swap(d[0], d[1]);
  const Image b = vw::client::render(d, v);
  EXPECT_EQ(a.rgba, b.rgba);
  const Rgba8 c = a.at_book(int(std::lround(px.x)), int(std::lround(px.y)));
  EXPECT_EQ(c, vw::client::shade(kBlue, {0, 0, 1}));
  // Without the near box the far one is there.
  const Image red_only = vw::client::render({&d[1], 1}, v);
  EXPECT_TRUE(reddish(red_only.at_book(int(std::lround(px.x)), int(std::lround(px.y)))));
}

TEST(ClientRender, NearPlaneClipsFloorBehindEye) {
  // Two huge triangles, both crossing z = n: dropped, the floor would vanish; divided without
  // clipping, the parts behind the eye would wrap into the sky.
  const vw::Mesh floor = *vw::primitives::plane(50, 50, 1);
  const Drawable d{&floor, Pose::identity(), kFloor};
  const auto v = viewer_at({0, 0.5f, 0}, {0, 0.5f, -1});
  vw::client::RenderStats stats;
  const RenderOptions opt;
  const Image img = vw::client::render({&d, 1}, v, opt, &stats);
  EXPECT_EQ(stats.triangles, 2u);
  EXPECT_EQ(stats.clipped, 2u);
  const Rgba8 shaded = vw::client::shade(kFloor, {0, 1, 0}, opt);
  const int horizon = (img.height - 1) / 2;  // a horizontal view: the horizon is the centre row
  int floor_rows = 0;
  for (int y = 0; y < img.height; ++y) {
    for (int x = 0; x < img.width; ++x) {
      const Rgba8 c = img.at_book(x, y);
      ASSERT_TRUE(c == shaded || c == opt.background) << x << "," << y;  // nothing else
      if (y < horizon - 4) {
        ASSERT_EQ(c, shaded) << x << "," << y;
      }
      if (y > horizon + 1) {
        ASSERT_EQ(c, opt.background) << x << "," << y;
      }
    }
    if (img.at_book(img.width / 2, y) == shaded) ++floor_rows;
  }
  EXPECT_GE(floor_rows, horizon - 4);
}

TEST(ClientRender, NearPlaneCutsGeometryCloserThanNear) {
  // The side planes alone already keep points behind the eye out; this is what the near plane
  // adds: nothing between the eye and z = n is drawn, and a box it cuts is open at the cut.
  auto cfg = display();
  cfg.near_dist = 0.5f;
  const auto v = *vw::client::make_viewer(cfg, *vw::look_at_pose({0, 0, 0}, {0, 0, -1}, {0, 1, 0}));
  const vw::Mesh inside_near = *vw::primitives::box({0.1f, 0.1f, 0.1f});
  const vw::Mesh cut = *vw::primitives::box({0.3f, 0.3f, 0.3f});
  RenderOptions no_cull;
  no_cull.cull_back_faces = false;
  const Drawable hidden{&inside_near, Pose::translation({0, 0, -0.3f}), kRed};  // 0.2 .. 0.4 m
  const Image none = vw::client::render({&hidden, 1}, v, no_cull);
  EXPECT_EQ(none.rgba, Image(none.width, none.height, no_cull.background).rgba);
  // 0.3 .. 0.9 m: the front face is cut away, the inside of the far face shows.
  const Drawable open{&cut, Pose::translation({0, 0, -0.6f}), kRed};
  const Image inside = vw::client::render({&open, 1}, v, no_cull);
  EXPECT_EQ(inside.at_book(320, 180), vw::client::shade(kRed, {0, 0, -1}, no_cull));
  const Image culled = vw::client::render({&open, 1}, v);  // its inside faces are back faces
  EXPECT_EQ(culled.at_book(320, 180), RenderOptions{}.background);
}

TEST(ClientRender, BackFaceCullingKeepsTheFacesWeSee) {
  const World w;
  const auto drawables = w.room();
  const auto v = standard_viewer();
  RenderOptions cull, no_cull;
  no_cull.cull_back_faces = false;
  vw::client::RenderStats s_cull, s_all;
  const Image a = vw::client::render(drawables, v, cull, &s_cull);
  const Image b = vw::client::render(drawables, v, no_cull, &s_all);
  // Closed boxes behind a depth test: culling the back faces changes nothing on screen. With the
  // winding test inverted it would remove the faces we see.
  EXPECT_EQ(a.rgba, b.rgba);
  EXPECT_GT(s_cull.culled, s_all.culled);

  // One triangle, counter-clockwise seen from +z, in front of an eye looking down -z.
  const vw::Mesh tri{{{-1, 0, 0}, {1, 0, 0}, {0, 1, 0}}, {{0, 1, 2}}};
  const auto ve = viewer_at({0, 0.3f, 3}, {0, 0.3f, 0});
  const Drawable front{&tri, Pose::identity(), kRed};
  const Drawable back{&tri, {*vw::from_axis_angle({0, 1, 0}, vw::kPi), {0, 0, 0}}, kRed};
  auto red_pixels = [](const Image& img) {
    int n = 0;
    for (int row = 0; row < img.height; ++row)
      for (int x = 0; x < img.width; ++x) n += reddish(img.at(x, row));
    return n;
  };
  EXPECT_GT(red_pixels(vw::client::render({&front, 1}, ve, cull)), 1000);
  EXPECT_EQ(red_pixels(vw::client::render({&back, 1}, ve, cull)), 0);
  EXPECT_GT(red_pixels(vw::client::render({&back, 1}, ve, no_cull)), 1000);
}

TEST(ClientRender, StereoDisparityMatchesTheChain) {
  const World w;
  const vw::Mesh small = *vw::primitives::box({0.05f, 0.05f, 0.05f});
  std::vector<Drawable> d = w.room();
  d.back() = {&small, Pose::translation(kBoxCentre), kRed};
  const int m = 1280;
  const auto v = standard_viewer(m, 720);
  RenderOptions opt;
  opt.stereo = true;
  const Image img = vw::client::render(d, v, opt);
  ASSERT_EQ(img.width, 2 * m);
  const double left = red_centroid_x(img, 0, m), right = red_centroid_x(img, m, m);
  // m N t / (2 r D): D is the box's distance along the view axis.
  const float depth = std::sqrt(0.7f * 0.7f + 9.0f);
  const double expected = m * 0.1 * v.ipd / (2.0 * v.frustum.r * depth);
  // Centroids of rasterised blobs are good to about half a pixel each.
  EXPECT_NEAR(left - right, expected, 0.6);
  EXPECT_GT(expected, 12.0);  // a measurable disparity
  const auto pl = *vw::client::pixel_of(v, kBoxCentre, Eye::Left);
  const auto pr = *vw::client::pixel_of(v, kBoxCentre, Eye::Right);
  EXPECT_NEAR(pl.x - pr.x, expected, 1e-2);
  EXPECT_NEAR(left, pl.x, 0.6);
  EXPECT_NEAR(right, pr.x, 0.6);
}

TEST(ClientRender, PngRoundTripKeepsTopRowAtTheTop) {
  const World w;
  const auto drawables = w.room();
  const RenderOptions opt;
  const Image img = vw::client::render(drawables, standard_viewer(), opt);
  const auto dir = std::filesystem::path(testing::TempDir()) / "vw_client_render";
  std::filesystem::create_directories(dir);
  const std::string path = (dir / "room.png").string();
  ASSERT_TRUE(vw::client::write_png(path, img).has_value());
  int x = 0, y = 0, channels = 0;
  unsigned char* data = stbi_load(path.c_str(), &x, &y, &channels, 4);
  ASSERT_NE(data, nullptr);
  ASSERT_EQ(x, img.width);
  ASSERT_EQ(y, img.height);
  const std::vector<std::uint8_t> back(data, data + std::size_t(x) * y * 4);
  stbi_image_free(data);
  EXPECT_EQ(back, img.rgba);
  // First PNG row: sky; last: floor.
  EXPECT_EQ(Rgba8(back[320 * 4], back[320 * 4 + 1], back[320 * 4 + 2], back[320 * 4 + 3]),
            opt.background);
  const std::size_t last = (std::size_t(y - 1) * x + 320) * 4;
  EXPECT_EQ(Rgba8(back[last], back[last + 1], back[last + 2], back[last + 3]),
            vw::client::shade(kFloor, {0, 1, 0}, opt));
  std::cout << "[ rendered ] " << path << "\n";
  EXPECT_FALSE(vw::client::write_png((dir / "no/such/dir/x.png").string(), img).has_value());
}

TEST(ClientRender, PixelOfRejectsPointsNotInFront) {
  const auto v = standard_viewer();
  EXPECT_FALSE(vw::client::pixel_of(v, {0, 1.7f, 3}).has_value());  // the eye itself
  EXPECT_FALSE(vw::client::pixel_of(v, {0, 2.0f, 5}).has_value());  // behind
  const auto near_pt = vw::client::pixel_of(v, {0, 1.5f, 2});
  const auto far_pt = vw::client::pixel_of(v, {0, 0.5f, -2});
  ASSERT_TRUE(near_pt && far_pt);
  EXPECT_GT(near_pt->z, far_pt->z);
}

TEST(ClientRender, HundredThousandTrianglesFrame) {
  // A load figure, printed and not asserted (timings belong in benchmarks).
  const World w;
  const vw::Mesh sphere = *vw::primitives::ico_sphere(0.6f, 5);  // 20480 triangles
  std::vector<Drawable> d = w.room();
  for (int i = 0; i < 5; ++i) {
    d.push_back({&sphere,
                 Pose::translation({-2.4f + 1.2f * float(i), 0.8f, -1.5f}),
                 {Rgba8{uint8_t(60 + 40 * i), 120, uint8_t(220 - 40 * i), 255}}});
  }
  const auto v = standard_viewer(1280, 720);
  vw::client::RenderStats stats;
  (void)vw::client::render(d, v, {}, &stats);  // warm
  const auto t0 = std::chrono::steady_clock::now();
  const int frames = 5;
  for (int i = 0; i < frames; ++i) (void)vw::client::render(d, v, {}, &stats);
  const double ms =
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count() /
      frames;
  EXPECT_GE(stats.triangles, 5u * 20480u);
  EXPECT_GT(stats.pixels, 100000u);
  std::cout << "[  figure  ] 1280x720, " << stats.triangles << " triangles: " << ms << " ms/frame ("
            << stats.rasterised << " rasterised, " << stats.culled << " culled)\n";
  RenderOptions st;
  st.stereo = true;
  const Image img = vw::client::render(d, v, st);
  const auto dir = std::filesystem::path(testing::TempDir()) / "vw_client_render";
  std::filesystem::create_directories(dir);
  EXPECT_TRUE(vw::client::write_png((dir / "spheres_stereo.png").string(), img).has_value());
}
