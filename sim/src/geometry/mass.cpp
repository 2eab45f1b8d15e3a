#include "vw/geometry/mass.hpp"

#include <cmath>
#include <string>

#include <glm/mat3x3.hpp>
#include <glm/vec3.hpp>

#include "vw/geometry/halfedge.hpp"

namespace vw {

Result<MassProperties> mass_properties(const Mesh& mesh, float density) {
  if (!std::isfinite(density) || density <= 0.0f) {
    return fail("mass_properties: density must be a positive finite number (got " +
                std::to_string(density) + ")");
  }
  auto he = HalfEdgeMesh::build(mesh);
  if (!he) return std::unexpected(he.error());
  const HalfEdgeStats& s = he->stats();
  if (mesh.triangles.empty()) return fail("mass_properties: the mesh has no triangles");
  if (s.boundary_edges > 0) {
    return fail("mass_properties: the mesh is not closed (" + std::to_string(s.boundary_edges) +
                " boundary edges)");
  }
  if (s.nonmanifold_edges > 0 || s.misoriented_edges > 0) {
    return fail("mass_properties: the mesh is not consistently oriented (" +
                std::to_string(s.misoriented_edges) + " edges used twice in one direction, " +
                std::to_string(s.nonmanifold_edges) + " edges with more than two triangles)");
  }

  // Integrate relative to the box centre so a model far from the origin keeps its digits.
  glm::dvec3 lo(mesh.vertices[mesh.triangles[0][0]]), hi = lo;
  for (const Triangle& t : mesh.triangles) {
    for (std::uint32_t i : t) {
      lo = glm::min(lo, glm::dvec3(mesh.vertices[i]));
      hi = glm::max(hi, glm::dvec3(mesh.vertices[i]));
    }
  }
  const glm::dvec3 origin = 0.5 * (lo + hi);

  // Integrals of 1, x, y, z, x^2, y^2, z^2, xy, yz, zx over the solid (Eberly's order).
  double in[10] = {};
  auto sub = [](double w0, double w1, double w2, double& f1, double& f2, double& f3, double& g0,
                double& g1, double& g2) {
    const double t0 = w0 + w1, t1 = w0 * w0, t2 = t1 + w1 * t0;
    f1 = t0 + w2;
    f2 = t2 + w2 * f1;
    f3 = w0 * t1 + w1 * t2 + w2 * f2;
    g0 = f2 + w0 * (f1 + w0);
    g1 = f2 + w1 * (f1 + w1);
    g2 = f2 + w2 * (f1 + w2);
  };
  for (const Triangle& t : mesh.triangles) {
    const glm::dvec3 p0 = glm::dvec3(mesh.vertices[t[0]]) - origin;
    const glm::dvec3 p1 = glm::dvec3(mesh.vertices[t[1]]) - origin;
    const glm::dvec3 p2 = glm::dvec3(mesh.vertices[t[2]]) - origin;
    const glm::dvec3 d = glm::cross(p1 - p0, p2 - p0);  // twice the area times the normal
    double f1x, f2x, f3x, g0x, g1x, g2x, f1y, f2y, f3y, g0y, g1y, g2y, f1z, f2z, f3z, g0z, g1z, g2z;
    sub(p0.x, p1.x, p2.x, f1x, f2x, f3x, g0x, g1x, g2x);
    sub(p0.y, p1.y, p2.y, f1y, f2y, f3y, g0y, g1y, g2y);
    sub(p0.z, p1.z, p2.z, f1z, f2z, f3z, g0z, g1z, g2z);
    in[0] += d.x * f1x;
    in[1] += d.x * f2x;
    in[2] += d.y * f2y;
    in[3] += d.z * f2z;
    in[4] += d.x * f3x;
    in[5] += d.y * f3y;
    in[6] += d.z * f3z;
    in[7] += d.x * (p0.y * g0x + p1.y * g1x + p2.y * g2x);
    in[8] += d.y * (p0.z * g0y + p1.z * g1y + p2.z * g2y);
    in[9] += d.z * (p0.x * g0z + p1.x * g1z + p2.x * g2z);
  }
  const double scale[10] = {1.0 / 6,  1.0 / 24, 1.0 / 24,  1.0 / 24,  1.0 / 60,
                            1.0 / 60, 1.0 / 60, 1.0 / 120, 1.0 / 120, 1.0 / 120};
  for (int i = 0; i < 10; ++i) in[i] *= scale[i];

  const double volume = in[0];
  if (!(volume > 0.0)) {
    return fail("mass_properties: the enclosed volume is " + std::to_string(volume) +
                " m^3; the triangles must be counter-clockwise seen from outside");
  }
  const glm::dvec3 c(in[1] / volume, in[2] / volume, in[3] / volume);
  // Second moments about the centre of mass (parallel-axis theorem), per unit density.
  const double xx = in[4] - volume * c.x * c.x, yy = in[5] - volume * c.y * c.y,
               zz = in[6] - volume * c.z * c.z;
  const double xy = in[7] - volume * c.x * c.y, yz = in[8] - volume * c.y * c.z,
               zx = in[9] - volume * c.z * c.x;
  const double rho = density;
  MassProperties out;
  out.volume = static_cast<float>(volume);
  out.mass = static_cast<float>(rho * volume);
  out.center_of_mass = Vec3(c + origin);
  const auto f = [rho](double v) { return static_cast<float>(rho * v); };
  // Symmetric, so GLM's column-major order reads the same as the book's rows.
  out.inertia =
      Mat3(f(yy + zz), f(-xy), f(-zx), f(-xy), f(xx + zz), f(-yz), f(-zx), f(-yz), f(xx + yy));
  return out;
}

}  // namespace vw
