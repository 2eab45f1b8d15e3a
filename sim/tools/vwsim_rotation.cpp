// vwsim rotation: one rotation in every representation of section 3.3, as one JSON object.
#include <iostream>
#include <optional>
#include <string>

#include "cli_util.hpp"
#include "vw/geometry/quaternion.hpp"
#include "vw/geometry/rotation.hpp"
#include "vwsim_commands.hpp"

namespace vwsim {
namespace {

struct RotationArgs {
  std::string quat, axis_angle, ypr, matrix, apply;
};

// Typed-in matrices carry few digits (0.7071): accept them within this, then orthonormalise.
constexpr float kTypedMatrixTolerance = 2e-3f;

vw::Result<vw::Quat> parse_rotation(const RotationArgs& a) {
  using vw::cli::parse_list;
  if (!a.quat.empty()) {
    auto v = parse_list("--quat", a.quat, 4);
    if (!v) return std::unexpected(v.error());
    auto q = vw::normalize({(*v)[0], (*v)[1], (*v)[2], (*v)[3]});
    if (!q) return vw::fail("--quat: " + q.error().message);
    return *q;
  }
  if (!a.axis_angle.empty()) {
    auto v = parse_list("--axis-angle", a.axis_angle, 4);
    if (!v) return std::unexpected(v.error());
    auto q = vw::from_axis_angle({(*v)[0], (*v)[1], (*v)[2]}, vw::radians((*v)[3]));
    if (!q) return vw::fail("--axis-angle: " + q.error().message);
    return *q;
  }
  if (!a.ypr.empty()) {
    auto v = parse_list("--ypr", a.ypr, 3);
    if (!v) return std::unexpected(v.error());
    return vw::from_matrix(
        vw::rotation_ypr(vw::radians((*v)[0]), vw::radians((*v)[1]), vw::radians((*v)[2])));
  }
  auto v = parse_list("--matrix", a.matrix, 9);
  if (!v) return std::unexpected(v.error());
  const auto& m = *v;
  const vw::Mat3 r = vw::mat3_rows(m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8]);
  const vw::RotationCheck check = vw::check_rotation(r, kTypedMatrixTolerance);
  if (!check.valid()) return vw::fail("--matrix is not a rotation: " + check.describe());
  auto clean = vw::orthonormalize(r);
  if (!clean) return vw::fail("--matrix: " + clean.error().message);
  return vw::from_matrix(*clean);
}

int run_rotation(const RotationArgs& a) {
  const int given = !a.quat.empty() + !a.axis_angle.empty() + !a.ypr.empty() + !a.matrix.empty();
  if (given != 1) {
    return vw::cli::error_exit(
        "vwsim", "rotation: give exactly one of --quat, --axis-angle, --ypr, --matrix");
  }
  std::optional<vw::Vec3> point;
  if (!a.apply.empty()) {
    auto v = vw::cli::parse_list("--apply", a.apply, 3);
    if (!v) return vw::cli::error_exit("vwsim", v.error().message);
    point = vw::Vec3((*v)[0], (*v)[1], (*v)[2]);
  }
  auto parsed = parse_rotation(a);
  if (!parsed) return vw::cli::error_exit("vwsim", parsed.error().message);

  using vw::cli::num;
  const vw::Quat q = vw::canonical(*parsed);
  const vw::Mat3 r = vw::to_matrix(q);
  const vw::AxisAngle aa = vw::to_axis_angle(q);
  const vw::YprResult ypr = vw::to_ypr(r);
  nlohmann::ordered_json out;
  out["quaternion"] = {num(q.a), num(q.b), num(q.c), num(q.d)};
  out["axis_angle"] = {{"axis", vw::cli::vec(aa.axis)}, {"angle_deg", num(vw::degrees(aa.angle))}};
  out["ypr_deg"] = {num(vw::degrees(ypr.angles.yaw)), num(vw::degrees(ypr.angles.pitch)),
                    num(vw::degrees(ypr.angles.roll))};
  out["matrix"] = vw::cli::rows(r);
  out["gimbal_lock"] = ypr.gimbal_lock;
  if (point) out["applied"] = vw::cli::vec(vw::rotate(q, *point));
  std::cout << out.dump() << "\n";
  return 0;
}

}  // namespace

void add_rotation_command(CLI::App& app, int& status) {
  auto args = std::make_shared<RotationArgs>();
  CLI::App* cmd = app.add_subcommand(
      "rotation", "Convert one rotation between quaternion, axis-angle, yaw/pitch/roll and matrix");
  cmd->add_option("--quat", args->quat, "Quaternion A,B,C,D = (w,x,y,z); normalised");
  cmd->add_option("--axis-angle", args->axis_angle, "Axis and angle X,Y,Z,DEG");
  cmd->add_option("--ypr", args->ypr, "Yaw, pitch, roll in degrees: R = Ry Rx Rz (3.19)");
  cmd->add_option("--matrix", args->matrix, "Rotation matrix M11,...,M33, row by row");
  cmd->add_option("--apply", args->apply, "Also rotate the point X,Y,Z");
  cmd->callback([args, &status] { status = run_rotation(*args); });
}

}  // namespace vwsim
