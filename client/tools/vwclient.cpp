// vwclient: a thin client's command line. `matrices` prints the viewing chain a client builds
// for its own display and eyes: T_eye, T_can, T_vp, T_left, T_right and the full chains.
#include <iostream>
#include <memory>
#include <string>

#include <CLI/CLI.hpp>

#include "cli_util.hpp"
#include "vw/geometry/viewing.hpp"

namespace {

struct MatricesArgs {
  std::string pose, eye, target, up, fov_y, fov, convention = "book";
  double near_dist = 0, far_dist = 0, ipd = vw::kDefaultIpd;
  int width = 0, height = 0;
};

vw::Result<vw::Pose> parse_eye_pose(const MatricesArgs& a) {
  using vw::cli::parse_list;
  const bool look = !a.eye.empty() || !a.target.empty() || !a.up.empty();
  if (a.pose.empty() == !look) {
    return vw::fail("give either --pose, or all of --eye, --target and --up");
  }
  if (!a.pose.empty()) {
    auto v = parse_list("--pose", a.pose, 7);
    if (!v) return std::unexpected(v.error());
    auto q = vw::normalize({(*v)[0], (*v)[1], (*v)[2], (*v)[3]});
    if (!q) return vw::fail("--pose: " + q.error().message);
    return vw::Pose{*q, {(*v)[4], (*v)[5], (*v)[6]}};
  }
  if (a.eye.empty() || a.target.empty() || a.up.empty()) {
    return vw::fail("a look-at needs all of --eye, --target and --up");
  }
  auto e = parse_list("--eye", a.eye, 3);
  if (!e) return std::unexpected(e.error());
  auto t = parse_list("--target", a.target, 3);
  if (!t) return std::unexpected(t.error());
  auto u = parse_list("--up", a.up, 3);
  if (!u) return std::unexpected(u.error());
  return vw::look_at_pose({(*e)[0], (*e)[1], (*e)[2]}, {(*t)[0], (*t)[1], (*t)[2]},
                          {(*u)[0], (*u)[1], (*u)[2]});
}

vw::Result<vw::Frustum> parse_frustum(const MatricesArgs& a) {
  const auto near_d = static_cast<float>(a.near_dist), far_d = static_cast<float>(a.far_dist);
  if (a.fov_y.empty() == a.fov.empty()) return vw::fail("give exactly one of --fov-y and --fov");
  if (!(a.near_dist > 0)) return vw::fail("--near must be a positive distance");
  if (!(a.far_dist > a.near_dist)) return vw::fail("--far must be greater than --near");
  if (!a.fov_y.empty()) {
    auto v = vw::cli::parse_list("--fov-y", a.fov_y, 1);
    if (!v) return std::unexpected(v.error());
    const float aspect = static_cast<float>(a.width) / static_cast<float>(a.height);
    auto f = vw::symmetric_frustum(vw::radians((*v)[0]), aspect, near_d, far_d);
    if (!f) return vw::fail("--fov-y: " + f.error().message);
    return *f;
  }
  auto v = vw::cli::parse_list("--fov", a.fov, 4);
  if (!v) return std::unexpected(v.error());
  auto f = vw::asymmetric_frustum(vw::radians((*v)[0]), vw::radians((*v)[1]), vw::radians((*v)[2]),
                                  vw::radians((*v)[3]), near_d, far_d);
  if (!f) return vw::fail("--fov: " + f.error().message);
  return *f;
}

int run_matrices(const MatricesArgs& a) {
  auto fail = [](const std::string& m) {
    return vw::cli::error_exit("vwclient", "matrices: " + m);
  };
  if (a.width <= 0 || a.height <= 0) return fail("--width and --height must be positive pixels");
  if (!(a.ipd >= 0 && a.ipd < 1)) return fail("--ipd must be a distance in metres in [0, 1)");
  vw::Convention conv;
  if (a.convention == "book") {
    conv = vw::Convention::Book;
  } else if (a.convention == "opengl") {
    conv = vw::Convention::OpenGL;
  } else if (a.convention == "vulkan") {
    conv = vw::Convention::Vulkan;
  } else {
    return fail("--convention must be book, opengl or vulkan, not '" + a.convention + "'");
  }
  auto pose = parse_eye_pose(a);
  if (!pose) return fail(pose.error().message);
  auto frustum = parse_frustum(a);
  if (!frustum) return fail(frustum.error().message);

  const vw::ViewChain v =
      vw::view_chain(*pose, *frustum, a.width, a.height, static_cast<float>(a.ipd), conv);
  using vw::cli::rows;
  nlohmann::ordered_json out;
  out["eye"] = rows(v.eye);
  out["canonical"] = rows(v.canonical);
  out["viewport"] = rows(v.viewport);
  out["left"] = rows(v.left);
  out["right"] = rows(v.right);
  out["chain"] = {{"cyclopean", rows(v.cyclopean_chain())},
                  {"left", rows(v.left_chain())},
                  {"right", rows(v.right_chain())}};
  std::cout << out.dump() << "\n";
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"vwclient: a thin client of the virtual world"};
  app.require_subcommand(1);
  int status = 0;

  auto m = std::make_shared<MatricesArgs>();
  CLI::App* cmd = app.add_subcommand("matrices", "Print the viewing matrices for one eye pose");
  cmd->add_option("--pose", m->pose, "Head pose QW,QX,QY,QZ,PX,PY,PZ");
  cmd->add_option("--eye", m->eye, "Look-at: eye position X,Y,Z");
  cmd->add_option("--target", m->target, "Look-at: point looked at X,Y,Z");
  cmd->add_option("--up", m->up, "Look-at: up direction X,Y,Z");
  cmd->add_option("--fov-y", m->fov_y, "Symmetric frustum: vertical field of view, degrees");
  cmd->add_option("--fov", m->fov, "Asymmetric frustum: LEFT,RIGHT,UP,DOWN degrees (OpenXR)");
  cmd->add_option("--near", m->near_dist, "Near plane distance (positive)")->required();
  cmd->add_option("--far", m->far_dist, "Far plane distance (positive)")->required();
  cmd->add_option("--width", m->width, "Display width in pixels")->required();
  cmd->add_option("--height", m->height, "Display height in pixels")->required();
  cmd->add_option("--ipd", m->ipd, "Interpupillary distance in metres (default 0.064)");
  cmd->add_option("--convention", m->convention, "book (default), opengl or vulkan");
  cmd->callback([m, &status] { status = run_matrices(*m); });

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : 2;
  }
  return status;
}
