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
option(VW_FUZZ "Build the libFuzzer targets in fuzz/ (clang only: the fuzz preset)" OFF)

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
    -fno-sanitize-recover=all $<$<CXX_COMPILER_ID:GNU>:-Wno-error=maybe-uninitialized>)
  target_link_options(vw_options INTERFACE -fsanitize=${VW_SANITIZE})
  # GCC warns (-Wtsan) that ThreadSanitizer does not model the fences inside Asio's handler
  # allocator: an error under -Werror, so the TSan build keeps it a warning.
  if(VW_SANITIZE MATCHES "thread" AND CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
    target_compile_options(vw_options INTERFACE -Wno-error=tsan)
  endif()
endif()

if(VW_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    message(FATAL_ERROR "VW_FUZZ=ON needs clang for libFuzzer, not ${CMAKE_CXX_COMPILER_ID}: "
      "configure with `cmake --preset fuzz` (CMAKE_CXX_COMPILER=clang++)")
  endif()
  # Coverage for libFuzzer in every library the targets link; std::expected for clang-14.
  target_compile_options(vw_options INTERFACE -fsanitize=fuzzer-no-link)
  target_include_directories(vw_options SYSTEM BEFORE INTERFACE ${CMAKE_CURRENT_SOURCE_DIR}/fuzz/compat)
endif()

find_package(glm CONFIG REQUIRED)
find_package(CLI11 CONFIG REQUIRED)
find_package(TinyGLTF CONFIG REQUIRED)
find_package(nlohmann_json CONFIG REQUIRED)
find_package(FlatBuffers CONFIG REQUIRED)
find_package(spdlog CONFIG REQUIRED)

add_subdirectory(schema)
add_subdirectory(sim)
add_subdirectory(net)
add_subdirectory(server)
add_subdirectory(client)

if(VW_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
add_subdirectory(client/web)  # after enable_testing(): it registers the `web` tests
if(VW_BUILD_BENCH)
  add_subdirectory(bench)
endif()
if(VW_FUZZ)
  add_subdirectory(fuzz)
endif()
