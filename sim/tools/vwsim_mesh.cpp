// vwsim mesh-check FILE, vwsim inside FILE X,Y,Z: is a model coherent (section 3.1), and is a
// point inside it.
#include <iostream>
#include <memory>
#include <string>

#include <nlohmann/json.hpp>

#include "cli_util.hpp"
#include "vw/geometry/mesh_check.hpp"
#include "vw/meshio/mesh_io.hpp"
#include "vwsim_commands.hpp"

namespace vwsim {

namespace {

nlohmann::ordered_json report_json(const vw::MeshReport& r) {
  nlohmann::ordered_json j;
  j["vertices"] = r.vertices;
  j["triangles"] = r.triangles;
  j["edges"] = r.edges;
  j["boundary_edges"] = r.boundary_edges;
  j["nonmanifold_edges"] = r.nonmanifold_edges;
  j["closed"] = r.closed;
  j["oriented"] = r.oriented;
  j["self_intersections"] = r.self_intersections;
  j["euler_characteristic"] = r.euler_characteristic;
  j["genus"] = r.genus ? nlohmann::ordered_json(*r.genus) : nlohmann::ordered_json(nullptr);
  j["volume"] = r.volume ? nlohmann::ordered_json(vw::cli::num(static_cast<float>(*r.volume)))
                         : nlohmann::ordered_json(nullptr);
  j["coherent"] = r.coherent;
  return j;
}

// Why a mesh is not coherent, in the book's terms, for the error message.
std::string incoherence(const vw::MeshReport& r) {
  std::string why;
  auto add = [&](const std::string& s) { why += (why.empty() ? "" : "; ") + s; };
  if (r.triangles == 0) add("it has no triangles");
  if (r.boundary_edges > 0) {
    add("not closed: " + std::to_string(r.boundary_edges) + " boundary edges (the gas leaks out)");
  }
  if (r.nonmanifold_edges > 0) {
    add(std::to_string(r.nonmanifold_edges) + " non-manifold edges (more than two triangles)");
  }
  if (r.misoriented_edges > 0) {
    add("not consistently oriented: " + std::to_string(r.misoriented_edges) +
        " edges used twice in one direction");
  }
  if (r.self_intersections > 0) {
    add(std::to_string(r.self_intersections) + " self-intersecting triangle pairs");
  }
  return why;
}

}  // namespace

void add_mesh_commands(CLI::App& app, int& status) {
  auto file = std::make_shared<std::string>();
  CLI::App* check =
      app.add_subcommand("mesh-check",
                         "Report a mesh's topology and whether it is coherent (closed, manifold, "
                         "oriented, not self-intersecting), as one JSON object");
  check->add_option("file", *file, "Mesh file: .obj, .gltf or .glb")->required();
  check->callback([file, &status] {
    auto mesh = vw::load_mesh(*file);
    if (!mesh) {
      status = vw::cli::error_exit("vwsim", mesh.error().message);
      return;
    }
    auto report = vw::check_mesh(*mesh);
    if (!report) {
      status = vw::cli::error_exit("vwsim", *file + ": " + report.error().message);
      return;
    }
    std::cout << report_json(*report).dump() << "\n";
    status = 0;
  });

  auto inside_file = std::make_shared<std::string>();
  auto point = std::make_shared<std::string>();
  CLI::App* inside = app.add_subcommand(
      "inside", "Is the point X,Y,Z inside a coherent mesh (the penny inside the dolphin)?");
  inside->add_option("file", *inside_file, "Mesh file: .obj, .gltf or .glb")->required();
  inside
      ->add_option("point", *point,
                   "Point X,Y,Z in metres, mesh frame (use -- before a "
                   "negative first coordinate)")
      ->required();
  inside->callback([inside_file, point, &status] {
    auto p = vw::cli::parse_list("inside", *point, 3);
    if (!p) {
      status = vw::cli::error_exit("vwsim", p.error().message);
      return;
    }
    auto mesh = vw::load_mesh(*inside_file);
    if (!mesh) {
      status = vw::cli::error_exit("vwsim", mesh.error().message);
      return;
    }
    auto report = vw::check_mesh(*mesh);
    if (!report) {
      status = vw::cli::error_exit("vwsim", *inside_file + ": " + report.error().message);
      return;
    }
    if (!report->coherent) {
      status = vw::cli::error_exit("vwsim", *inside_file +
                                                ": inside/outside is undefined: the "
                                                "mesh is not coherent: " +
                                                incoherence(*report));
      return;
    }
    const vw::Vec3 q((*p)[0], (*p)[1], (*p)[2]);
    const auto in = vw::point_inside(*mesh, q);
    if (!in) {
      status = vw::cli::error_exit(
          "vwsim", "the point " + *point + " lies on the surface of " + *inside_file);
      return;
    }
    std::cout << nlohmann::json{{"inside", *in}}.dump() << "\n";
    status = 0;
  });
}

}  // namespace vwsim
