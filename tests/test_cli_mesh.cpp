// vwsim mesh-check and vwsim inside, run as a user would, on the example files in tests/data.
#include <string>

#include <gtest/gtest.h>

#include "cli_runner.hpp"

using vwtest::run;

namespace {
const std::string kVwsim = VWSIM_PATH;
const std::string kData = VW_TEST_DATA;
}  // namespace

TEST(CliMesh, ReportOfAClosedTetrahedron) {
  const auto r = run(kVwsim, "mesh-check " + kData + "/tetra.obj");
  ASSERT_EQ(r.status, 0) << r.err;
  const auto j = r.json();
  const char* keys[] = {"vertices",
                        "triangles",
                        "edges",
                        "boundary_edges",
                        "nonmanifold_edges",
                        "closed",
                        "oriented",
                        "self_intersections",
                        "euler_characteristic",
                        "genus",
                        "volume",
                        "coherent"};
  ASSERT_EQ(j.size(), std::size(keys)) << r.out;
  for (const char* k : keys) EXPECT_TRUE(j.contains(k)) << k;
  EXPECT_EQ(j["vertices"], 4);
  EXPECT_EQ(j["triangles"], 4);
  EXPECT_EQ(j["edges"], 6);
  EXPECT_EQ(j["boundary_edges"], 0);
  EXPECT_EQ(j["closed"], true);
  EXPECT_EQ(j["oriented"], true);
  EXPECT_EQ(j["euler_characteristic"], 2);
  EXPECT_EQ(j["genus"], 0);
  EXPECT_NEAR(j["volume"].get<double>(), 1.0 / 6.0, 1e-6);
  EXPECT_EQ(j["coherent"], true);
}

TEST(CliMesh, OpenAndFlippedMeshesAreNotCoherent) {
  const auto open = run(kVwsim, "mesh-check " + kData + "/open_box.obj");
  ASSERT_EQ(open.status, 0) << open.err;
  const auto jo = open.json();
  EXPECT_EQ(jo["boundary_edges"], 3);
  EXPECT_EQ(jo["closed"], false);
  EXPECT_TRUE(jo["genus"].is_null());
  EXPECT_TRUE(jo["volume"].is_null());
  EXPECT_EQ(jo["coherent"], false);
  const auto flipped = run(kVwsim, "mesh-check " + kData + "/flipped.obj");
  ASSERT_EQ(flipped.status, 0) << flipped.err;
  const auto jf = flipped.json();
  EXPECT_EQ(jf["closed"], true);
  EXPECT_EQ(jf["oriented"], false);
  EXPECT_EQ(jf["coherent"], false);
}

TEST(CliMesh, PennyInsideTheDolphin) {
  auto in = run(kVwsim, "inside " + kData + "/tetra.obj 0.1,0.1,0.1");
  ASSERT_EQ(in.status, 0) << in.err;
  EXPECT_EQ(in.json()["inside"], true);
  auto out = run(kVwsim, "inside " + kData + "/tetra.obj 1,1,1");
  ASSERT_EQ(out.status, 0) << out.err;
  EXPECT_EQ(out.json()["inside"], false);
  auto neg = run(kVwsim, "inside " + kData + "/tetra.obj -0.1,0.1,0.1");
  ASSERT_EQ(neg.status, 0) << neg.err;
  EXPECT_EQ(neg.json()["inside"], false);
}

TEST(CliMesh, ErrorsNameTheFileAndTheProblem) {
  auto leaky = run(kVwsim, "inside " + kData + "/open_box.obj 0,0,0");
  EXPECT_NE(leaky.status, 0);
  EXPECT_NE(leaky.err.find("not closed"), std::string::npos) << leaky.err;
  auto missing = run(kVwsim, "mesh-check " + kData + "/no_such_file.obj");
  EXPECT_NE(missing.status, 0);
  EXPECT_NE(missing.err.find("no_such_file.obj"), std::string::npos) << missing.err;
  auto bad_point = run(kVwsim, "inside " + kData + "/tetra.obj 0,0");
  EXPECT_NE(bad_point.status, 0);
  EXPECT_EQ(bad_point.out.find("nan"), std::string::npos);
  auto unknown = run(kVwsim, "mesh-check " + kData + "/tetra.xyz");
  EXPECT_NE(unknown.status, 0);
}
