cmake_minimum_required(VERSION 3.25)
project(vworld VERSION 0.1.0 LANGUAGES CXX)

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

set(CMAKE_CXX_STANDARD 23)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)

option(VW_WERROR "Treat warnings as errors (CI turns this on)" OFF)
option(VW_BUILD_TESTS "Build the GoogleTest suite" ON)
option(VW_BUILD_BENCH "Build the Google Benchmark programs" ON)
set(VW_SANITIZE "" CACHE STRING "Sanitizers: '', 'address,undefined' or 'thread'")

# One place for warnings and float flags: every target of ours links vw_options.
add_library(vw_options INTERFACE)
target_compile_options(vw_options INTERFACE -Wall -Wextra -Wpedantic -Wshadow -Wconversion
  -Wno-sign-conversion -ffp-contract=off)
# GCC 12 reports false -Wrestrict errors inside libstdc++ string concatenation at -O3 (GCC bug
# 105329), so the warning is off for GCC 12 only.
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU" AND CMAKE_CXX_COMPILER_VERSION VERSION_LESS 13)
  target_compile_options(vw_options INTERFACE -Wno-restrict)
endif()
if(VW_WERROR)
  target_compile_options(vw_options INTERFACE -Werror)
endif()
if(VW_SANITIZE)
  # GCC 12's sanitizer instrumentation makes -Wmaybe-uninitialized misfire inside libstdc++
  # (<regex>, std::function); the release CI build keeps it as an error.
  target_compile_options(vw_options INTERFACE -fsanitize=${VW_SANITIZE} -fno-omit-frame-pointer
    -fno-sanitize-recover=all -Wno-error=maybe-uninitialized)
  target_link_options(vw_options INTERFACE -fsanitize=${VW_SANITIZE})
endif()

find_package(glm CONFIG REQUIRED)
find_package(CLI11 CONFIG REQUIRED)
find_package(TinyGLTF CONFIG REQUIRED)
find_package(nlohmann_json CONFIG REQUIRED)
find_package(FlatBuffers CONFIG REQUIRED)
find_package(spdlog CONFIG REQUIRED)

add_subdirectory(schema)
add_subdirectory(sim)
add_subdirectory(server)
add_subdirectory(client)

if(VW_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
if(VW_BUILD_BENCH)
  add_subdirectory(bench)
endif()
