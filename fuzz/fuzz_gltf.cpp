// glTF 2.0 (mesh_io.hpp): the input as a .glb (when it starts with the binary magic) or .gltf
// file; an error value or a mesh that passes validate_mesh (indices in range, finite coordinates).
#include <cstdint>
#include <cstring>

#include "fuzz_input.hpp"
#include "vw/geometry/mesh.hpp"
#include "vw/meshio/mesh_io.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const bool binary = size >= 4 && std::memcmp(data, "glTF", 4) == 0;
  auto mesh = vw::load_gltf(vwfuzz::write_temp(binary ? "mesh.glb" : "mesh.gltf", {data, size}));
  if (mesh && !vw::validate_mesh(*mesh)) __builtin_trap();
  return 0;
}
