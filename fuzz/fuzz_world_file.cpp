// World files (world_file.hpp): the input as world.json beside a copy of the test data's models
// (so meshes it names by file can load), read and checked; any result but a crash is fine.
#include <cstdint>
#include <filesystem>

#include "fuzz_input.hpp"
#include "vw/world/world_file.hpp"

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  namespace fs = std::filesystem;
  const fs::path data = VW_FUZZ_DATA "/worlds";
  for (const char* f : {"scene.gltf", "models/wedge.obj"}) {
    fs::create_directories((vwfuzz::temp_dir() / f).parent_path());
    fs::copy_file(data / f, vwfuzz::temp_dir() / f, fs::copy_options::overwrite_existing);
  }
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  (void)vw::read_world_file(vwfuzz::write_temp("world.json", {data, size}));
  return 0;
}
