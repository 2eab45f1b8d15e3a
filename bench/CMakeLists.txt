find_package(benchmark CONFIG REQUIRED)
# Peers for side-by-side figures, benchmarks only: raw Embree, and Bullet (never in sim/).
find_package(embree 3 CONFIG REQUIRED)
find_package(Bullet REQUIRED)  # BulletConfig.cmake: BULLET_ROOT_DIR, BULLET_INCLUDE_DIRS, BULLET_LIBRARIES

file(GLOB VW_BENCH_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/bench_*.cpp)
add_executable(vw_bench ${VW_BENCH_SOURCES})
target_link_libraries(vw_bench PRIVATE vw_world vw_geometry vw_meshio $<TARGET_NAME_IF_EXISTS:vw_net>
  $<TARGET_NAME_IF_EXISTS:vw_server> vw_options benchmark::benchmark_main
  embree ${BULLET_LIBRARIES})
# BULLET_INCLUDE_DIRS is relative to BULLET_ROOT_DIR; SYSTEM keeps Bullet's own warnings out of -Werror.
target_include_directories(vw_bench SYSTEM PRIVATE ${BULLET_ROOT_DIR}/${BULLET_INCLUDE_DIRS})
target_compile_definitions(vw_bench PRIVATE ${BULLET_DEFINITIONS})
# The bots' half of the secure handshake (ServerTick) is the tests' ClientChannel.
target_include_directories(vw_bench PRIVATE ${PROJECT_SOURCE_DIR}/tests)
