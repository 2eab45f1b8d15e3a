// Wavefront OBJ (mesh_io.hpp): the input as a .obj file; an error value or a mesh that passes
// validate_mesh (indices in range, finite coordinates).
#include <cstdint>

#include "fuzz_input.hpp"
#include "vw/geometry/mesh.hpp"
#include "vw/meshio/mesh_io.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  auto mesh = vw::load_obj(vwfuzz::write_temp("mesh.obj", {data, size}));
  if (mesh && !vw::validate_mesh(*mesh)) __builtin_trap();
  return 0;
}
