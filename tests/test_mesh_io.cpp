// OBJ and glTF 2.0 loading: every supported form, and every malformed file an error, not a crash.
#include <algorithm>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <unistd.h>
#include <nlohmann/json.hpp>

#include "vw/geometry/mesh_check.hpp"
#include "vw/geometry/primitives.hpp"
#include "vw/meshio/mesh_io.hpp"

namespace {

namespace fs = std::filesystem;
using vw::Mesh;
using vw::Triangle;

// A fresh directory per test under the system temp directory.
class MeshIo : public ::testing::Test {
 protected:
  void SetUp() override {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    dir_ = fs::temp_directory_path() /
           ("vw_mesh_io_" + std::string(info->name()) + "_" + std::to_string(::getpid()));
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }

  std::string write(const std::string& name, const std::string& text) {
    const std::string path = (dir_ / name).string();
    std::ofstream(path, std::ios::binary) << text;
    return path;
  }
  std::string write(const std::string& name, const std::vector<unsigned char>& bytes) {
    const std::string path = (dir_ / name).string();
    std::ofstream(path, std::ios::binary)
        .write(reinterpret_cast<const char*>(bytes.data()), std::streamsize(bytes.size()));
    return path;
  }

  // Expects an error whose message contains every fragment.
  static void expect_error(const vw::Result<Mesh>& r, const std::vector<std::string>& parts) {
    ASSERT_FALSE(r.has_value()) << "expected an error containing '" << parts[0] << "'";
    for (const auto& p : parts) {
      EXPECT_NE(r.error().message.find(p), std::string::npos)
          << "'" << p << "' not in: " << r.error().message;
    }
  }

  fs::path dir_;
};

// ---------------------------------------------------------------------------------------------
// OBJ

TEST_F(MeshIo, ObjAllFaceFormsAndNegativeIndices) {
  const std::string path = write("forms.obj", R"(# every corner form
mtllib forms.mtl
o thing
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0   # trailing comment
v 0 0 1 1.0
vt 0 0
vt 1 0
vt 1 1
vn 0 0 1
g group
usemtl red
s 1
f 1 2 3
f 1/1 2/2 3/3
f 1//1 2//1 3//1
f 1/1/1 2/2/1 3/3/1
f -5 -4 -3
f	1/1/1   3/3/1 4/1/1	5/2/1
l 1 2
)");
  auto m = vw::load_obj(path);
  ASSERT_TRUE(m) << m.error().message;
  EXPECT_EQ(m->vertices.size(), 5u);
  ASSERT_EQ(m->triangles.size(), 7u);
  for (int i = 0; i < 5; ++i) EXPECT_EQ(m->triangles[i], (Triangle{0, 1, 2})) << i;
  EXPECT_EQ(m->triangles[5], (Triangle{0, 2, 3})) << "quad fan-triangulated";
  EXPECT_EQ(m->triangles[6], (Triangle{0, 3, 4}));
  EXPECT_EQ(m->vertices[4], vw::Vec3(0, 0, 1));
}

TEST_F(MeshIo, ObjCrLfAndForwardReferences) {
  auto m = vw::load_obj(write("crlf.obj", "f 1 2 3\r\nv 0 0 0\r\nv 1 0 0\r\nv 0 1 0\r\n"));
  ASSERT_TRUE(m) << m.error().message;
  EXPECT_EQ(m->triangles.size(), 1u);
}

TEST_F(MeshIo, ObjErrorsNameFileAndLine) {
  expect_error(vw::load_obj(write("bad_number.obj", "v 0 0 0\nv 1 x 0\nv 0 1 0\nf 1 2 3\n")),
               {"bad_number.obj:2:", "bad number 'x'"});
  expect_error(vw::load_obj(write("range.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n\nf 1 2 4\n")),
               {"range.obj:5:", "index 4 is out of range", "3 vertices"});
  expect_error(vw::load_obj(write("relative.obj", "v 0 0 0\nv 1 0 0\nf -1 -2 -3\n")),
               {"relative.obj:3:", "-3"});
  expect_error(vw::load_obj(write("zero.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n")),
               {"zero.obj:4:", "index 0"});
  expect_error(vw::load_obj(write("two.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\n")),
               {"two.obj:4:", "at least 3 vertices", "got 2"});
  expect_error(vw::load_obj(write("empty.obj", "")), {"empty.obj:1:", "no faces"});
  expect_error(vw::load_obj(write("verts_only.obj", "v 0 0 0\nv 1 0 0\n")),
               {"verts_only.obj:2:", "no faces"});
  expect_error(vw::load_obj(write("short_v.obj", "v 0 0\n")), {"short_v.obj:1:", "3 coordinates"});
  expect_error(vw::load_obj(write("inf.obj", "v 0 0 1e99\n")), {"inf.obj:1:", "bad number"});
  expect_error(vw::load_obj(write("bad_vt.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1/a 2 3\n")),
               {"bad_vt.obj:4:", "texture index 'a'"});
  expect_error(vw::load_obj(write("parts.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1/1/1/1 2 3\n")),
               {"parts.obj:4:", "more than 3 parts"});
  expect_error(vw::load_obj((dir_ / "missing.obj").string()), {"missing.obj", "cannot open"});
}

TEST_F(MeshIo, ObjGarbageNeverCrashes) {
  const std::string junk[] = {"f",          "f ////",
                              "v",          "v 1 2 3 4 5 6 7 8",
                              "f 1/ 2/ 3/", "f 99999999999999999999 1 2",
                              "v nan 0 0",  "\0\0\0",
                              "f -0 1 2",   "v 1e-400 0 0\nf 1 1 1"};
  for (const auto& text : junk) {
    auto m = vw::load_obj(write("junk.obj", text));
    (void)m;  // error or mesh, but no crash
  }
  SUCCEED();
}

TEST_F(MeshIo, SaveObjRoundTripsExactly) {
  auto sphere = vw::primitives::uv_sphere(1.2345f, 13, 7);
  ASSERT_TRUE(sphere);
  const std::string path = (dir_ / "sphere.obj").string();
  ASSERT_TRUE(vw::save_obj(*sphere, path));
  auto back = vw::load_mesh(path);
  ASSERT_TRUE(back) << back.error().message;
  EXPECT_EQ(back->vertices, sphere->vertices);
  EXPECT_EQ(back->triangles, sphere->triangles);
  EXPECT_FALSE(vw::save_obj(*sphere, (dir_ / "no" / "such" / "dir.obj").string()));
}

TEST_F(MeshIo, LoadMeshRejectsUnknownExtension) {
  expect_error(vw::load_mesh(write("model.stl", "solid x\n")), {"model.stl", "'.stl'", ".obj"});
  auto upper = vw::load_mesh(write("TETRA.OBJ", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"));
  EXPECT_TRUE(upper) << upper.error().message;
}

// ---------------------------------------------------------------------------------------------
// glTF

std::string base64(const std::vector<unsigned char>& in) {
  static const char* table = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
  std::string out;
  for (std::size_t i = 0; i < in.size(); i += 3) {
    std::uint32_t n = std::uint32_t(in[i]) << 16;
    if (i + 1 < in.size()) n |= std::uint32_t(in[i + 1]) << 8;
    if (i + 2 < in.size()) n |= in[i + 2];
    out += table[(n >> 18) & 63];
    out += table[(n >> 12) & 63];
    out += i + 1 < in.size() ? table[(n >> 6) & 63] : '=';
    out += i + 2 < in.size() ? table[n & 63] : '=';
  }
  return out;
}

template <class T>
void append(std::vector<unsigned char>& buf, const T& value) {
  unsigned char bytes[sizeof(T)];
  std::memcpy(bytes, &value, sizeof(T));
  buf.insert(buf.end(), bytes, bytes + sizeof(T));
}

// A unit box as exporters write it: 24 vertices (4 per face, split for normals), u16 indices.
struct GltfBox {
  std::vector<unsigned char> bin;
  std::size_t positions_bytes = 0;
  std::size_t index_count = 0;
};

GltfBox box_buffer() {
  auto box = *vw::primitives::box({1, 1, 1});
  GltfBox g;
  std::vector<std::uint16_t> indices;
  for (const Triangle& t : box.triangles) {
    for (std::uint32_t v : t) {
      // Every corner gets its own copy of the position, as in a flat-shaded export.
      indices.push_back(static_cast<std::uint16_t>(indices.size()));
      append(g.bin, box.vertices[v]);
    }
  }
  g.positions_bytes = g.bin.size();
  for (auto i : indices) append(g.bin, i);
  g.index_count = indices.size();
  return g;
}

// The JSON of a one-box scene; `uri` empty means the GLB binary chunk.
std::string box_json(const GltfBox& g, const std::string& uri, const std::string& node_extra = "",
                     int index_type = 5123, std::size_t position_count = 36,
                     int position_type = 5126) {
  std::string buffer = "{\"byteLength\": " + std::to_string(g.bin.size()) +
                       (uri.empty() ? "" : ", \"uri\": \"" + uri + "\"") + "}";
  return R"({"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
  "nodes": [{"mesh": 0)" +
         node_extra + R"(}],
  "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
  "buffers": [)" +
         buffer + R"(],
  "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": )" +
         std::to_string(g.positions_bytes) + R"(},
                  {"buffer": 0, "byteOffset": )" +
         std::to_string(g.positions_bytes) + R"(, "byteLength": )" +
         std::to_string(g.bin.size() - g.positions_bytes) + R"(}],
  "accessors": [{"bufferView": 0, "componentType": )" +
         std::to_string(position_type) + R"(, "count": )" + std::to_string(position_count) +
         R"(, "type": "VEC3"},
                {"bufferView": 1, "componentType": )" +
         std::to_string(index_type) + R"(, "count": )" + std::to_string(g.index_count) +
         R"(, "type": "SCALAR"}]})";
}

std::string data_uri(const std::vector<unsigned char>& bin) {
  return "data:application/octet-stream;base64," + base64(bin);
}

std::vector<unsigned char> glb(std::string json, std::vector<unsigned char> bin) {
  while (json.size() % 4 != 0) json += ' ';
  while (bin.size() % 4 != 0) bin.push_back(0);
  std::vector<unsigned char> out;
  append(out, std::uint32_t{0x46546C67});  // "glTF"
  append(out, std::uint32_t{2});
  append(out, static_cast<std::uint32_t>(12 + 8 + json.size() + 8 + bin.size()));
  append(out, static_cast<std::uint32_t>(json.size()));
  append(out, std::uint32_t{0x4E4F534A});  // "JSON"
  out.insert(out.end(), json.begin(), json.end());
  append(out, static_cast<std::uint32_t>(bin.size()));
  append(out, std::uint32_t{0x004E4942});  // "BIN\0"
  out.insert(out.end(), bin.begin(), bin.end());
  return out;
}

void expect_unit_box(const vw::Result<Mesh>& m, double volume = 8.0) {
  ASSERT_TRUE(m) << m.error().message;
  EXPECT_EQ(m->vertices.size(), 8u) << "36 exported corners weld to 8 shared vertices";
  EXPECT_EQ(m->triangles.size(), 12u);
  auto r = vw::check_mesh(*m);
  ASSERT_TRUE(r);
  EXPECT_TRUE(r->coherent);
  ASSERT_TRUE(r->volume);
  EXPECT_NEAR(*r->volume, volume, 1e-4);
}

TEST_F(MeshIo, GltfWithEmbeddedBufferIsWelded) {
  const GltfBox g = box_buffer();
  expect_unit_box(vw::load_gltf(write("box.gltf", box_json(g, data_uri(g.bin)))));
}

TEST_F(MeshIo, GltfWithExternalBuffer) {
  const GltfBox g = box_buffer();
  write("box.bin", g.bin);
  expect_unit_box(vw::load_mesh(write("external.gltf", box_json(g, "box.bin"))));
}

TEST_F(MeshIo, GlbBinaryChunk) {
  const GltfBox g = box_buffer();
  expect_unit_box(vw::load_mesh(write("box.glb", glb(box_json(g, ""), g.bin))));
}

TEST_F(MeshIo, GltfNodeTransformsAreApplied) {
  const GltfBox g = box_buffer();
  auto m = vw::load_gltf(write(
      "moved.gltf",
      box_json(
          g, data_uri(g.bin),
          R"(, "translation": [10, 0, 0], "rotation": [0, 0.7071068, 0, 0.7071068], "scale": [2, 1, 1])")));
  expect_unit_box(m, 16.0);
  float min_x = 1e9f, max_x = -1e9f, max_z = -1e9f;
  for (const auto& v : m->vertices) {
    min_x = std::min(min_x, v.x);
    max_x = std::max(max_x, v.x);
    max_z = std::max(max_z, v.z);
  }
  // Scaled by 2 in x, then turned 90 degrees about y: x extent 2 (from z), z extent 4.
  EXPECT_NEAR(min_x, 9.0f, 1e-5f);
  EXPECT_NEAR(max_x, 11.0f, 1e-5f);
  EXPECT_NEAR(max_z, 2.0f, 1e-5f);

  // A mirroring scale keeps the triangles counter-clockwise from outside.
  expect_unit_box(vw::load_gltf(
      write("mirror.gltf", box_json(g, data_uri(g.bin), R"(, "scale": [-1, 1, 1])"))));
}

// The node-by-node reading world files use: names, transforms, extras, meshes in their own frame.
TEST_F(MeshIo, GltfSceneNodeByNode) {
  const GltfBox g = box_buffer();
  auto s = vw::read_gltf_scene(write(
      "scene.gltf",
      box_json(
          g, data_uri(g.bin),
          R"(, "name": "crate", "translation": [1, 2, 3], "extras": {"kind": "dynamic", "mass": 2})")));
  ASSERT_TRUE(s) << s.error().message;
  ASSERT_EQ(s->nodes.size(), 1u);
  const vw::GltfNode& n = s->nodes[0];
  EXPECT_EQ(n.index, 0);
  EXPECT_EQ(n.name, "crate");
  EXPECT_EQ(n.mesh, 0);
  EXPECT_EQ(n.world[3], glm::dvec4(1, 2, 3, 1));
  EXPECT_EQ(nlohmann::json::parse(n.extras_json),
            nlohmann::json::parse(R"({"kind": "dynamic", "mass": 2})"));
  ASSERT_EQ(s->meshes.size(), 1u);
  EXPECT_EQ(s->meshes[0].index, 0);
  EXPECT_FALSE(s->meshes[0].base_color) << "no material";
  expect_unit_box(s->meshes[0].mesh);  // welded, in the mesh's frame (not moved by the node)

  expect_error(
      vw::load_gltf(write("long.gltf", box_json(g, data_uri(g.bin),
                                                R"(, "name": "bad", "rotation": [0, 0, 0, 2])"))),
      {"long.gltf", "node \"bad\"", "field \"rotation\"", "not a unit quaternion"});
  std::string draco = box_json(g, data_uri(g.bin));
  draco.insert(1, R"("extensionsRequired": ["KHR_draco_mesh_compression"], )");
  expect_error(vw::load_gltf(write("draco.gltf", draco)),
               {"draco.gltf", "requires glTF extensions", "KHR_draco_mesh_compression"});
}

TEST_F(MeshIo, GltfStripAndFanModes) {
  // A quad as a 4-vertex strip and as a fan, no indices.
  std::vector<unsigned char> bin;
  for (vw::Vec3 v : {vw::Vec3(0, 0, 0), vw::Vec3(1, 0, 0), vw::Vec3(0, 1, 0), vw::Vec3(1, 1, 0)}) {
    append(bin, v);
  }
  auto json = [&](int mode) {
    return R"({"asset": {"version": "2.0"}, "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "mode": )" +
           std::to_string(mode) + R"(}]}], "buffers": [{"byteLength": 48, "uri": ")" +
           data_uri(bin) + R"("}], "bufferViews": [{"buffer": 0, "byteLength": 48}],
  "accessors": [{"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3"}]})";
  };
  auto strip = vw::load_gltf(write("strip.gltf", json(5)));
  ASSERT_TRUE(strip) << strip.error().message;
  ASSERT_EQ(strip->triangles.size(), 2u);
  EXPECT_EQ(strip->triangles[0], (Triangle{0, 1, 2}));
  EXPECT_EQ(strip->triangles[1], (Triangle{2, 1, 3})) << "odd strip triangles are reversed";
  auto fan = vw::load_gltf(write("fan.gltf", json(6)));
  ASSERT_TRUE(fan) << fan.error().message;
  ASSERT_EQ(fan->triangles.size(), 2u);
  EXPECT_EQ(fan->triangles[1], (Triangle{0, 2, 3}));
  expect_error(vw::load_gltf(write("points.gltf", json(0))), {"points.gltf", "no triangles"});
}

TEST_F(MeshIo, GltfIndexOutOfRangeNamesTheAccessor) {
  GltfBox g = box_buffer();
  const std::uint16_t bad = 99;
  std::memcpy(g.bin.data() + g.positions_bytes + 2 * 7, &bad, 2);
  expect_error(vw::load_gltf(write("index.gltf", box_json(g, data_uri(g.bin)))),
               {"index.gltf", "accessor 1", "indices", "element 7 is 99", "36 elements"});
}

TEST_F(MeshIo, GltfAccessorPastBufferEndNamesTheAccessor) {
  const GltfBox g = box_buffer();
  expect_error(
      vw::load_gltf(write("past.gltf", box_json(g, data_uri(g.bin), "", 5123, 37))),
      {"past.gltf", "accessor 0", "POSITION", "37 elements", "run past the end of bufferView 0"});
}

TEST_F(MeshIo, GltfWrongComponentTypeNamesTheAccessor) {
  const GltfBox g = box_buffer();
  expect_error(vw::load_gltf(write("float_index.gltf", box_json(g, data_uri(g.bin), "", 5126))),
               {"float_index.gltf", "accessor 1", "componentType", "5126"});
  expect_error(
      vw::load_gltf(write("short_pos.gltf", box_json(g, data_uri(g.bin), "", 5123, 36, 5123))),
      {"short_pos.gltf", "accessor 0", "componentType must be FLOAT"});
}

TEST_F(MeshIo, GltfGarbageNeverCrashes) {
  const GltfBox g = box_buffer();
  expect_error(vw::load_gltf(write("junk.gltf", "{not json")), {"junk.gltf", "not a valid glTF"});
  expect_error(vw::load_gltf(write("empty.gltf", "")), {"empty.gltf", "empty"});
  expect_error(vw::load_gltf((dir_ / "missing.glb").string()), {"missing.glb", "cannot open"});
  auto truncated = glb(box_json(g, ""), g.bin);
  truncated.resize(truncated.size() / 2);
  expect_error(vw::load_gltf(write("truncated.glb", truncated)), {"truncated.glb"});
  // Cycles in the node graph must not loop forever.
  const std::string cyclic = R"({"asset": {"version": "2.0"}, "scenes": [{"nodes": [0]}],
      "nodes": [{"children": [1]}, {"children": [0]}]})";
  auto c = vw::load_gltf(write("cyclic.gltf", cyclic));
  EXPECT_FALSE(c);
  // Byte flips of a valid GLB: whatever happens, it is a value, not a crash.
  const auto good = glb(box_json(g, ""), g.bin);
  for (std::size_t i = 0; i < good.size(); i += 7) {
    auto bytes = good;
    bytes[i] = static_cast<unsigned char>(bytes[i] ^ 0x5A);
    (void)vw::load_gltf(write("flip.glb", bytes));
  }
}

#ifdef VW_TEST_DATA
// The example files the CLI tests use: their reports are part of the contract.
TEST(MeshData, ExampleFilesReportAsDocumented) {
  const std::string dir = VW_TEST_DATA;
  auto tetra = vw::load_mesh(dir + "/tetra.obj");
  ASSERT_TRUE(tetra) << tetra.error().message;
  auto rt = vw::check_mesh(*tetra);
  ASSERT_TRUE(rt);
  EXPECT_TRUE(rt->coherent);
  EXPECT_EQ(rt->edges, 6u);
  ASSERT_TRUE(rt->volume);
  EXPECT_NEAR(*rt->volume, 1.0 / 6.0, 1e-6);

  auto open = vw::load_mesh(dir + "/open_box.obj");
  ASSERT_TRUE(open) << open.error().message;
  auto ro = vw::check_mesh(*open);
  ASSERT_TRUE(ro);
  EXPECT_EQ(ro->boundary_edges, 3u);
  EXPECT_FALSE(ro->closed);

  auto flipped = vw::load_mesh(dir + "/flipped.obj");
  ASSERT_TRUE(flipped) << flipped.error().message;
  auto rf = vw::check_mesh(*flipped);
  ASSERT_TRUE(rf);
  EXPECT_TRUE(rf->closed);
  EXPECT_FALSE(rf->oriented);
}
#endif

}  // namespace
