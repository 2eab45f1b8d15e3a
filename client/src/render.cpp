#include "vw/client/render.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <utility>

#include <glm/geometric.hpp>

#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wconversion"
#pragma GCC diagnostic ignored "-Wsign-conversion"
#pragma GCC diagnostic ignored "-Wshadow"
#pragma GCC diagnostic ignored "-Wpedantic"
#pragma GCC diagnostic ignored "-Wmissing-field-initializers"
#define STB_IMAGE_WRITE_IMPLEMENTATION
#include <stb_image_write.h>
#pragma GCC diagnostic pop

#include "vw/geometry/quaternion.hpp"

namespace vw::client {

Image::Image(int w, int h, Rgba8 fill) : width(std::max(w, 0)), height(std::max(h, 0)) {
  rgba.resize(static_cast<std::size_t>(width) * static_cast<std::size_t>(height) * 4);
  for (std::size_t i = 0; i < rgba.size(); i += 4) {
    rgba[i] = fill.r, rgba[i + 1] = fill.g, rgba[i + 2] = fill.b, rgba[i + 3] = fill.a;
  }
}

Rgba8 Image::at(int col, int row) const {
  const std::size_t i = (static_cast<std::size_t>(row) * width + col) * 4;
  return {rgba[i], rgba[i + 1], rgba[i + 2], rgba[i + 3]};
}

void Image::set(int col, int row, Rgba8 c) {
  const std::size_t i = (static_cast<std::size_t>(row) * width + col) * 4;
  rgba[i] = c.r, rgba[i + 1] = c.g, rgba[i + 2] = c.b, rgba[i + 3] = c.a;
}

namespace {

Vec3 unit_light(const RenderOptions& o) {
  const float len = glm::length(o.to_light);
  return len > 0 && std::isfinite(len) ? o.to_light / len : Vec3{0, 1, 0};
}

std::uint8_t channel(std::uint8_t c, float s) {
  return static_cast<std::uint8_t>(std::clamp(static_cast<float>(c) * s + 0.5f, 0.0f, 255.0f));
}

Rgba8 shade_unit(Rgba8 c, const Vec3& unit_normal, const Vec3& unit_light_dir, float ambient) {
  const float lambert = std::max(0.0f, glm::dot(unit_normal, unit_light_dir));
  const float s = std::clamp(ambient + (1 - ambient) * lambert, 0.0f, 1.0f);
  return {channel(c.r, s), channel(c.g, s), channel(c.b, s), c.a};
}

// A vertex after the whole chain T_vp T_can [T_left|T_right] T_eye T_rb, negated: the book's
// T_p puts z_eye in w, which is negative in front of the eye; (-x, -y, -z, -w) is the same
// projective point with w = -z_eye, the distance in front of the eye. Division gives book pixels
// (x, y) and the book's depth z (near +1, far -1).
struct ClipVertex {
  float x, y, z, w;
};

// Clip planes in homogeneous space, as distances that are >= 0 inside. Near is exact in eye
// space (-z_eye >= near); far is depth >= -1; the four sides are a guard band one screen wide
// around the image, so most triangles are never cut and the rasteriser's bounding box trims
// the rest, while keeping screen coordinates small enough for float edge functions.
constexpr int kPlanes = 6;

struct ClipBounds {
  float near_w;
  float x_lo, x_hi, y_lo, y_hi;  // pixel coordinates of the guard band
};

inline float plane_distance(const ClipVertex& v, int plane, const ClipBounds& b) {
  switch (plane) {
    case 0:
      return v.w - b.near_w;
    case 1:
      return v.z + v.w;
    case 2:
      return v.x - b.x_lo * v.w;
    case 3:
      return b.x_hi * v.w - v.x;
    case 4:
      return v.y - b.y_lo * v.w;
    default:
      return b.y_hi * v.w - v.y;
  }
}

inline std::uint8_t outcode(const ClipVertex& v, const ClipBounds& b) {
  std::uint8_t code = 0;
  for (int p = 0; p < kPlanes; ++p) {
    if (plane_distance(v, p, b) < 0) code = static_cast<std::uint8_t>(code | (1u << p));
  }
  return code;
}

// Sutherland-Hodgman in homogeneous space, only against the planes in `planes`. A triangle cut
// by six planes has at most 9 vertices.
constexpr int kMaxPolygon = 12;
struct Polygon {
  std::array<ClipVertex, kMaxPolygon> v;
  int n = 0;
};

void clip_polygon(Polygon& poly, std::uint8_t planes, const ClipBounds& b) {
  Polygon out;
  for (int p = 0; p < kPlanes && poly.n > 0; ++p) {
    if ((planes & (1u << p)) == 0) continue;
    out.n = 0;
    for (int i = 0; i < poly.n; ++i) {
      const ClipVertex& cur = poly.v[i];
      const ClipVertex& nxt = poly.v[(i + 1) % poly.n];
      const float dc = plane_distance(cur, p, b), dn = plane_distance(nxt, p, b);
      if (dc >= 0) out.v[out.n++] = cur;
      if ((dc >= 0) != (dn >= 0)) {
        const float t = dc / (dc - dn);
        out.v[out.n++] = {cur.x + t * (nxt.x - cur.x), cur.y + t * (nxt.y - cur.y),
                          cur.z + t * (nxt.z - cur.z), cur.w + t * (nxt.w - cur.w)};
      }
    }
    poly = out;
  }
}

struct ScreenVertex {
  float x, y, z;  // book pixels (lower-left origin) and book depth
};

// One eye's part of the image and its depth buffer.
struct Target {
  Image* image;
  int x0;             // first column of this eye in the image
  int width, height;  // this eye's size
  float* depth;
  std::size_t pixels = 0;
};

// Exactly one of two triangles sharing an edge owns a pixel centre that lies on it: the rule
// flips with the edge's direction.
inline bool owns_edge(float dx, float dy) {
  return dy > 0 || (dy == 0 && dx < 0);
}

void raster_triangle(ScreenVertex a, ScreenVertex b, ScreenVertex c, Rgba8 colour, Target& t) {
  float area = (b.x - a.x) * (c.y - a.y) - (b.y - a.y) * (c.x - a.x);
  if (!(std::fabs(area) > 0)) return;           // degenerate (or NaN)
  if (area < 0) std::swap(b, c), area = -area;  // culling is off: draw both windings
  const float min_x = std::min({a.x, b.x, c.x}), max_x = std::max({a.x, b.x, c.x});
  const float min_y = std::min({a.y, b.y, c.y}), max_y = std::max({a.y, b.y, c.y});
  // Pixel centres are on integers (3.49).
  const int x_begin = std::max(0, static_cast<int>(std::ceil(min_x)));
  const int x_end = std::min(t.width - 1, static_cast<int>(std::floor(max_x)));
  const int y_begin = std::max(0, static_cast<int>(std::ceil(min_y)));
  const int y_end = std::min(t.height - 1, static_cast<int>(std::floor(max_y)));
  if (x_begin > x_end || y_begin > y_end) return;

  // Edge function of the edge p -> q at pixel (x, y); >= 0 on the inside of a CCW triangle.
  // e0 (edge b -> c) is a's barycentric weight times area, and so on.
  struct Edge {
    float dx, dy, ox, oy;
    bool owned;
    float at(float x, float y) const { return dx * (y - oy) - dy * (x - ox); }
  };
  const Edge e[3] = {{c.x - b.x, c.y - b.y, b.x, b.y, owns_edge(c.x - b.x, c.y - b.y)},
                     {a.x - c.x, a.y - c.y, c.x, c.y, owns_edge(a.x - c.x, a.y - c.y)},
                     {b.x - a.x, b.y - a.y, a.x, a.y, owns_edge(b.x - a.x, b.y - a.y)}};
  // Depth after division is affine in screen space, so it steps by dzdx along a row.
  const float inv_area = 1.0f / area;
  const float dzdx = -(e[0].dy * a.z + e[1].dy * b.z + e[2].dy * c.z) * inv_area;

  const int stride = t.image->width;
  for (int y = y_begin; y <= y_end; ++y) {
    const float fy = static_cast<float>(y), fx0 = static_cast<float>(x_begin);
    const float w0 = e[0].at(fx0, fy), w1 = e[1].at(fx0, fy), w2 = e[2].at(fx0, fy);
    const float z_row = (w0 * a.z + w1 * b.z + w2 * c.z) * inv_area;
    const int row_from_top = t.image->height - 1 - y;  // the book's row 0 is the bottom
    float* depth_row = t.depth + static_cast<std::size_t>(y) * t.width;
    std::uint8_t* px =
        t.image->rgba.data() + (static_cast<std::size_t>(row_from_top) * stride + t.x0) * 4;
    for (int x = x_begin; x <= x_end; ++x) {
      const float k = static_cast<float>(x - x_begin);
      const float v0 = w0 - e[0].dy * k, v1 = w1 - e[1].dy * k, v2 = w2 - e[2].dy * k;
      const bool inside = (v0 > 0 || (v0 == 0 && e[0].owned)) &&
                          (v1 > 0 || (v1 == 0 && e[1].owned)) &&
                          (v2 > 0 || (v2 == 0 && e[2].owned));
      if (!inside) continue;
      const float z = z_row + dzdx * k;
      // The book's T_can maps near to +1 and far to -1: LARGER depth is NEARER, so the test
      // is '>' and the buffer starts below -1.
      if (!(z > depth_row[x])) continue;
      depth_row[x] = z;
      std::uint8_t* p = px + static_cast<std::size_t>(x) * 4;
      p[0] = colour.r, p[1] = colour.g, p[2] = colour.b, p[3] = colour.a;
      ++t.pixels;
    }
  }
}

inline ScreenVertex divide(const ClipVertex& v) {
  const float inv = 1.0f / v.w;  // w >= near > 0 after clipping
  return {v.x * inv, v.y * inv, v.z * inv};
}

// Twice the signed area in book pixels (y up): > 0 for counter-clockwise, i.e. a front face.
// Nothing in T_vp T_can T_eye mirrors (n / z_eye > 0 in front, positive scales), so a face
// that is CCW seen from outside stays CCW on the screen when its outside faces the eye.
float signed_area(const ScreenVertex* s, int n) {
  float sum = 0;
  for (int i = 0; i < n; ++i) {
    const ScreenVertex& p = s[i];
    const ScreenVertex& q = s[(i + 1) % n];
    sum += p.x * q.y - q.x * p.y;
  }
  return sum;
}

void render_eye(std::span<const Drawable> drawables, const Viewer& viewer, Eye eye,
                const RenderOptions& opt, Target& target, RenderStats& stats,
                std::vector<ClipVertex>& clip, std::vector<std::uint8_t>& codes) {
  const ViewChain chain = viewer.chain(Convention::Book);
  const Mat4 view = eye_chain(chain, eye);  // T_vp T_can [T_left|T_right] T_eye
  const float m = static_cast<float>(viewer.width), n = static_cast<float>(viewer.height);
  const ClipBounds bounds{-viewer.frustum.n, -m, 2 * m, -n, 2 * n};
  const Vec3 light = unit_light(opt);

  for (const Drawable& d : drawables) {
    if (d.mesh == nullptr) continue;
    const Mesh& mesh = *d.mesh;
    const Mat4 t = view * d.pose.matrix();  // (3.41) / (3.51): T_rb acts first
    clip.resize(mesh.vertices.size());
    codes.resize(mesh.vertices.size());
    for (std::size_t i = 0; i < mesh.vertices.size(); ++i) {
      const Vec4 h = t * Vec4(mesh.vertices[i], 1.0f);
      clip[i] = {-h.x, -h.y, -h.z, -h.w};
      codes[i] = outcode(clip[i], bounds);
    }
    const std::size_t nv = mesh.vertices.size();
    for (const Triangle& tri : mesh.triangles) {
      ++stats.triangles;
      if (tri[0] >= nv || tri[1] >= nv || tri[2] >= nv) continue;  // invalid mesh: skip
      const std::uint8_t c0 = codes[tri[0]], c1 = codes[tri[1]], c2 = codes[tri[2]];
      if ((c0 & c1 & c2) != 0) {  // wholly outside one plane
        ++stats.culled;
        continue;
      }
      Polygon poly;
      poly.v[0] = clip[tri[0]], poly.v[1] = clip[tri[1]], poly.v[2] = clip[tri[2]];
      poly.n = 3;
      if (const std::uint8_t any = c0 | c1 | c2; any != 0) {
        clip_polygon(poly, any, bounds);
        ++stats.clipped;
        if (poly.n < 3) continue;
      }
      std::array<ScreenVertex, kMaxPolygon> s;
      for (int i = 0; i < poly.n; ++i) s[i] = divide(poly.v[i]);
      const float area = signed_area(s.data(), poly.n);
      if (opt.cull_back_faces && !(area > 0)) {
        ++stats.culled;
        continue;
      }
      const Vec3& p0 = mesh.vertices[tri[0]];
      const Vec3 normal_model = glm::cross(mesh.vertices[tri[1]] - p0, mesh.vertices[tri[2]] - p0);
      const float len = glm::length(normal_model);
      if (!(len > 0)) continue;  // degenerate in the model: no face to see
      const Rgba8 colour =
          shade_unit(d.colour, rotate(d.pose.q, normal_model / len), light, opt.ambient);
      for (int i = 1; i + 1 < poly.n; ++i) {
        raster_triangle(s[0], s[i], s[i + 1], colour, target);
        ++stats.rasterised;
      }
    }
  }
}

}  // namespace

Rgba8 shade(Rgba8 colour, const Vec3& world_normal, const RenderOptions& options) {
  const float len = glm::length(world_normal);
  const Vec3 n = len > 0 ? world_normal / len : Vec3{0, 0, 0};
  return shade_unit(colour, n, unit_light(options), options.ambient);
}

Image render(std::span<const Drawable> drawables, const Viewer& viewer,
             const RenderOptions& options, RenderStats* stats_out) {
  const int eyes = options.stereo ? 2 : 1;
  Image image(viewer.width * eyes, viewer.height, options.background);
  if (viewer.width <= 0 || viewer.height <= 0) return image;
  std::vector<float> depth(static_cast<std::size_t>(viewer.width) * viewer.height);
  std::vector<ClipVertex> clip;
  std::vector<std::uint8_t> codes;
  RenderStats stats;
  const Eye which[2] = {options.stereo ? Eye::Left : Eye::Cyclopean, Eye::Right};
  for (int e = 0; e < eyes; ++e) {
    std::fill(depth.begin(), depth.end(), std::numeric_limits<float>::lowest());
    Target target{&image, e * viewer.width, viewer.width, viewer.height, depth.data()};
    render_eye(drawables, viewer, which[e], options, target, stats, clip, codes);
    stats.pixels += target.pixels;
  }
  if (stats_out != nullptr) *stats_out = stats;
  return image;
}

std::optional<Vec3> pixel_of(const Viewer& viewer, const Vec3& world_point, Eye eye) {
  const Vec4 h = eye_chain(viewer.chain(Convention::Book), eye) * Vec4(world_point, 1.0f);
  // The book's T_p leaves z_eye in w; in front of the near plane means z_eye <= n < 0.
  if (!(h.w <= viewer.frustum.n)) return std::nullopt;
  return Vec3(h) / h.w;
}

Result<void> write_png(const std::string& path, const Image& image) {
  if (image.width <= 0 || image.height <= 0) return fail("write_png: " + path + ": empty image");
  if (stbi_write_png(path.c_str(), image.width, image.height, 4, image.rgba.data(),
                     image.width * 4) == 0) {
    return fail("write_png: cannot write " + path +
                " (does the directory exist and is it "
                "writable?)");
  }
  return {};
}

}  // namespace vw::client
