// The command-line forms other checks depend on: vwsim rotation and vwclient matrices.
#include <unistd.h>
#include <cmath>
#include <string>

#include <gtest/gtest.h>

#include "cli_runner.hpp"

using vwtest::run;

namespace {

const std::string kVwsim = VWSIM_PATH;
const std::string kVwclient = VWCLIENT_PATH;
const double kS = 1.0 / std::sqrt(2.0);

void expect_list(const nlohmann::json& j, std::initializer_list<double> want, double tol) {
  ASSERT_TRUE(j.is_array()) << j.dump();
  ASSERT_EQ(j.size(), want.size()) << j.dump();
  std::size_t i = 0;
  for (double w : want) EXPECT_NEAR(j[i++].get<double>(), w, tol) << j.dump();
}

void expect_rows(const nlohmann::json& rows, const std::vector<std::vector<double>>& want,
                 double tol) {
  ASSERT_EQ(rows.size(), want.size()) << rows.dump();
  for (std::size_t r = 0; r < want.size(); ++r) {
    ASSERT_EQ(rows[r].size(), want[r].size());
    for (std::size_t c = 0; c < want[r].size(); ++c) {
      EXPECT_NEAR(rows[r][c].get<double>(), want[r][c], tol) << "row " << r << " col " << c;
    }
  }
}

void expect_bad(const std::string& program, const std::string& args, const std::string& word) {
  const auto r = run(program, args);
  EXPECT_NE(r.status, 0) << args;
  EXPECT_NE(r.err.find(word), std::string::npos) << args << " -> stderr: " << r.err;
  EXPECT_EQ(r.out.find("nan"), std::string::npos) << r.out;
  EXPECT_EQ(r.out.find("null"), std::string::npos) << r.out;
}

}  // namespace

TEST(CliRotation, YawByNinetyFromEveryForm) {
  const std::string forms[] = {
      "--quat 0.70710678,0,0.70710678,0",
      "--axis-angle 0,1,0,90",
      "--ypr 90,0,0",
      "--matrix 0,0,1,0,1,0,-1,0,0",
  };
  for (const auto& form : forms) {
    const auto r = run(kVwsim, "rotation " + form + " --apply 1,0,0");
    ASSERT_EQ(r.status, 0) << form << ": " << r.err;
    const auto j = r.json();
    expect_list(j["quaternion"], {kS, 0, kS, 0}, 1e-6);
    expect_list(j["axis_angle"]["axis"], {0, 1, 0}, 1e-6);
    EXPECT_NEAR(j["axis_angle"]["angle_deg"].get<double>(), 90, 1e-4);
    expect_list(j["ypr_deg"], {90, 0, 0}, 1e-3);
    expect_rows(j["matrix"], {{0, 0, 1}, {0, 1, 0}, {-1, 0, 0}}, 1e-6);
    EXPECT_EQ(j["gimbal_lock"], false);
    // The guide's correction of the book: (1,0,0) goes to (0,0,-1).
    expect_list(j["applied"], {0, 0, -1}, 1e-6);
  }
}

TEST(CliRotation, KeysInOrderAndNoApplyWithoutFlag) {
  const auto r = run(kVwsim, "rotation --quat 1,0,0,0");
  ASSERT_EQ(r.status, 0) << r.err;
  const auto j = r.json();
  EXPECT_FALSE(j.contains("applied"));
  EXPECT_EQ(r.out.rfind("{\"quaternion\":", 0), 0u) << r.out;
  expect_list(j["quaternion"], {1, 0, 0, 0}, 0);
  EXPECT_EQ(j["axis_angle"]["angle_deg"], 0.0);
  expect_list(j["ypr_deg"], {0, 0, 0}, 0);
}

TEST(CliRotation, GimbalLockIsReported) {
  const auto r = run(kVwsim, "rotation --ypr 30,90,10");
  ASSERT_EQ(r.status, 0) << r.err;
  const auto j = r.json();
  EXPECT_EQ(j["gimbal_lock"], true);
  expect_list(j["ypr_deg"], {20, 90, 0}, 0.1);  // only alpha - gamma survives (3.27)
}

TEST(CliRotation, CompositeFromBookTable) {
  const auto r = run(kVwsim, "rotation --quat 0,0,0,1 --apply 1,2,3");  // roll by pi
  ASSERT_EQ(r.status, 0) << r.err;
  const auto j = r.json();
  expect_list(j["axis_angle"]["axis"], {0, 0, 1}, 1e-6);
  EXPECT_NEAR(j["axis_angle"]["angle_deg"].get<double>(), 180, 1e-4);
  expect_list(j["applied"], {-1, -2, 3}, 1e-6);
}

TEST(CliRotation, BadArgumentsNameTheFlag) {
  expect_bad(kVwsim, "rotation --quat 0,0,0,0", "--quat");
  expect_bad(kVwsim, "rotation --quat 1,0,0", "--quat");
  expect_bad(kVwsim, "rotation --quat 1,0,x,0", "--quat");
  expect_bad(kVwsim, "rotation --quat nan,0,0,0", "--quat");
  expect_bad(kVwsim, "rotation --axis-angle 0,0,0,45", "--axis-angle");
  expect_bad(kVwsim, "rotation --ypr 1,2", "--ypr");
  expect_bad(kVwsim, "rotation --matrix 1,0,0,0,1,0,0,0,-1", "mirror");
  expect_bad(kVwsim, "rotation --matrix 2,0,0,0,2,0,0,0,2", "stretching");
  expect_bad(kVwsim, "rotation --matrix 1,0.5,0,0,1,0,0,0,1", "shearing");
  expect_bad(kVwsim, "rotation --ypr 1,2,3 --quat 1,0,0,0", "exactly one");
  expect_bad(kVwsim, "rotation", "exactly one");
  expect_bad(kVwsim, "rotation --ypr 0,0,0 --apply 1,2", "--apply");
  expect_bad(kVwsim, "frobnicate", "frobnicate");
}

TEST(CliMatrices, LookAtDown_ZWithBookConvention) {
  const auto r = run(kVwclient,
                     "matrices --eye 0,0,0 --target 0,0,-1 --up 0,1,0 --fov-y 90 --near 1 "
                     "--far 3 --width 200 --height 100 --ipd 0.1");
  ASSERT_EQ(r.status, 0) << r.err;
  const auto j = r.json();
  expect_rows(j["eye"], {{1, 0, 0, 0}, {0, 1, 0, 0}, {0, 0, 1, 0}, {0, 0, 0, 1}}, 1e-6);
  // n = -1, f = -3, t = 1, r = 2: T_can = T_st T_p from (3.45), (3.47).
  expect_rows(j["canonical"], {{-0.5, 0, 0, 0}, {0, -1, 0, 0}, {0, 0, -2, -3}, {0, 0, 1, 0}}, 1e-5);
  expect_rows(j["viewport"], {{100, 0, 0, 99.5}, {0, 50, 0, 49.5}, {0, 0, 1, 0}, {0, 0, 0, 1}},
              1e-5);
  expect_rows(j["left"], {{1, 0, 0, 0.05}, {0, 1, 0, 0}, {0, 0, 1, 0}, {0, 0, 0, 1}}, 1e-6);
  expect_rows(j["right"], {{1, 0, 0, -0.05}, {0, 1, 0, 0}, {0, 0, 1, 0}, {0, 0, 0, 1}}, 1e-6);
  ASSERT_TRUE(j["chain"].contains("cyclopean"));
  ASSERT_TRUE(j["chain"].contains("left"));
  ASSERT_TRUE(j["chain"].contains("right"));
  // The chain maps the centre of the near plane to the centre pixel, depth +1.
  const auto& c = j["chain"]["cyclopean"];
  const double x = 0, y = 0, z = -1;
  double h[4];
  for (int row = 0; row < 4; ++row) {
    h[row] = c[row][0].get<double>() * x + c[row][1].get<double>() * y +
             c[row][2].get<double>() * z + c[row][3].get<double>();
  }
  EXPECT_NEAR(h[0] / h[3], 99.5, 1e-4);
  EXPECT_NEAR(h[1] / h[3], 49.5, 1e-4);
  EXPECT_NEAR(h[2] / h[3], 1, 1e-5);
}

TEST(CliMatrices, PoseAndConventions) {
  const std::string base =
      "matrices --pose 1,0,0,0,0,1.7,0 --fov -45,45,40,-50 --near 0.1 --far 100 --width 1440 "
      "--height 1600";
  const auto book = run(kVwclient, base);
  ASSERT_EQ(book.status, 0) << book.err;
  expect_rows(book.json()["eye"], {{1, 0, 0, 0}, {0, 1, 0, -1.7}, {0, 0, 1, 0}, {0, 0, 0, 1}},
              1e-6);
  const auto gl = run(kVwclient, base + " --convention opengl");
  ASSERT_EQ(gl.status, 0) << gl.err;
  const auto gl_json = gl.json();
  const auto& p = gl_json["canonical"];
  EXPECT_NEAR(p[3][2].get<double>(), -1, 1e-6);   // w = -z
  EXPECT_NEAR(p[0][0].get<double>(), 1.0, 1e-5);  // 2n/(r-l) with tan 45 on both sides
  const auto vk = run(kVwclient, base + " --convention vulkan");
  ASSERT_EQ(vk.status, 0) << vk.err;
  EXPECT_NEAR(vk.json()["viewport"][1][1].get<double>(), -800, 1e-4);  // y down
}

TEST(CliMatrices, BadArgumentsNameTheFlag) {
  const std::string view = " --fov-y 90 --near 0.1 --far 10 --width 10 --height 10";
  expect_bad(kVwclient, "matrices --eye 0,0,0 --target 0,5,0 --up 0,1,0" + view, "parallel");
  expect_bad(kVwclient, "matrices --eye 0,0,0 --target 0,0,0 --up 0,1,0" + view, "target");
  expect_bad(kVwclient, "matrices --eye 0,0,0 --target 0,0,-1" + view, "--up");
  expect_bad(kVwclient, "matrices --pose 0,0,0,0,0,0,0" + view, "--pose");
  expect_bad(kVwclient, "matrices --pose 1,0,0,0,0,0" + view, "--pose");
  expect_bad(kVwclient,
             "matrices --pose 1,0,0,0,0,0,0 --fov-y 90 --near 1 --far 0.5 --width 10 --height 10",
             "--far");
  expect_bad(kVwclient,
             "matrices --pose 1,0,0,0,0,0,0 --fov-y 90 --near 0 --far 5 --width 10 --height 10",
             "--near");
  expect_bad(kVwclient,
             "matrices --pose 1,0,0,0,0,0,0 --fov-y 190 --near 1 --far 5 --width 10 --height 10",
             "field of view");
  expect_bad(kVwclient,
             "matrices --pose 1,0,0,0,0,0,0 --fov 30,-30,20,-20 --near 1 --far 5 --width 10 "
             "--height 10",
             "left");
  expect_bad(kVwclient, "matrices --pose 1,0,0,0,0,0,0" + view + " --convention directx",
             "--convention");
  expect_bad(kVwclient,
             "matrices --pose 1,0,0,0,0,0,0 --fov-y 90 --near 1 --far 5 --width 0 --height 10",
             "--width");
  expect_bad(kVwclient, "matrices --pose 1,0,0,0,0,0,0 --fov-y 90 --width 10 --height 10",
             "--near");
}
