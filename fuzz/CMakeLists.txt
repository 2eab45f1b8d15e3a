# libFuzzer targets, one per decoder (VW_FUZZ=ON, clang only: the `fuzz` preset). Each target
# links only the libraries of its decoder; scripts/fuzz.sh builds and runs them.
set(VW_FUZZ_TARGETS "")
function(vw_fuzz_target name)
  add_executable(fuzz_${name} ${CMAKE_CURRENT_SOURCE_DIR}/fuzz_${name}.cpp)
  target_link_libraries(fuzz_${name} PRIVATE ${ARGN} vw_options)
  target_compile_options(fuzz_${name} PRIVATE -fsanitize=fuzzer)
  target_link_options(fuzz_${name} PRIVATE -fsanitize=fuzzer)
  target_compile_definitions(fuzz_${name} PRIVATE VW_FUZZ_DATA="${PROJECT_SOURCE_DIR}/tests/data")
  set(VW_FUZZ_TARGETS ${VW_FUZZ_TARGETS} fuzz_${name} PARENT_SCOPE)
endfunction()

vw_fuzz_target(frames vw_net)
vw_fuzz_target(envelope vw_net)
vw_fuzz_target(datagram vw_net)
vw_fuzz_target(snapshot vw_net)
vw_fuzz_target(pose_codec vw_net)
vw_fuzz_target(token vw_net)
vw_fuzz_target(channel vw_net)
vw_fuzz_target(websocket vw_net)
vw_fuzz_target(slot vw_net)
vw_fuzz_target(client_session vw_client)
vw_fuzz_target(world_file vw_world)
vw_fuzz_target(obj vw_meshio)
vw_fuzz_target(gltf vw_meshio)
# The HTTP parser is pure: its one source, without the rest of vw_server (vw_net for the
# WebSocket handshake's accept key).
vw_fuzz_target(http vw_net)
target_sources(fuzz_http PRIVATE ${PROJECT_SOURCE_DIR}/server/src/http.cpp)
target_include_directories(fuzz_http PRIVATE ${PROJECT_SOURCE_DIR}/server/include)

# The seed corpus writer (an ordinary program: fuzz/corpus/ is committed, this regenerates it).
add_executable(fuzz_make_corpus ${CMAKE_CURRENT_SOURCE_DIR}/make_corpus.cpp)
target_link_libraries(fuzz_make_corpus PRIVATE vw_net vw_options)

add_custom_target(vw_fuzz DEPENDS ${VW_FUZZ_TARGETS} fuzz_make_corpus)
