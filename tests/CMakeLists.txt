find_package(GTest CONFIG REQUIRED)
include(GoogleTest)

file(GLOB VW_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/test_*.cpp)
add_executable(vw_tests ${VW_TEST_SOURCES})
target_link_libraries(vw_tests PRIVATE vw_world vw_geometry vw_meshio vw_schema $<TARGET_NAME_IF_EXISTS:vw_net> $<TARGET_NAME_IF_EXISTS:vw_client> vw_server vw_options nlohmann_json::nlohmann_json
  GTest::gtest_main
  GTest::gmock)
target_compile_definitions(vw_tests PRIVATE
  VW_TEST_DATA="${CMAKE_CURRENT_SOURCE_DIR}/data"
  VWSIM_PATH="$<TARGET_FILE:vwsim>"
  VWCLIENT_PATH="$<TARGET_FILE:vwclient>"
  VWSERVER_PATH="$<TARGET_FILE:vwserver>"
  VWBOTS_PATH="$<TARGET_FILE:vwbots>")
add_dependencies(vw_tests vwsim vwclient vwserver vwbots)
find_package(SQLite3 REQUIRED)
target_link_libraries(vw_tests PRIVATE SQLite::SQLite3)  # test_persistence.cpp
gtest_discover_tests(vw_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 120)

# vwrelay: the lossy TCP + UDP relay of scripts/fault-test.sh (standalone Asio, one source).
find_package(Threads REQUIRED)
add_executable(vwrelay ${CMAKE_CURRENT_SOURCE_DIR}/relay/vwrelay.cpp)
target_link_libraries(vwrelay PRIVATE CLI11::CLI11 Threads::Threads vw_options)
target_compile_definitions(vwrelay PRIVATE ASIO_STANDALONE ASIO_NO_DEPRECATED)
target_compile_definitions(vw_tests PRIVATE VW_FUZZ_DIR="${PROJECT_SOURCE_DIR}/fuzz")  # test_fuzz_regressions.cpp

# vw_region_tests: the region servers (tests/region/), on their own so that building them does
# not rebuild the whole suite; the NATS tests start a real nats-server (skipped when absent).
file(GLOB VW_REGION_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/region/test_*.cpp)
add_executable(vw_region_tests ${VW_REGION_TEST_SOURCES})
target_include_directories(vw_region_tests PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(vw_region_tests PRIVATE vw_server vw_client vw_world vw_options
  nlohmann_json::nlohmann_json GTest::gtest_main)
target_compile_definitions(vw_region_tests PRIVATE VW_TEST_DATA="${CMAKE_CURRENT_SOURCE_DIR}/data"
  VW_DOCS_DIR="${PROJECT_SOURCE_DIR}/docs" VWSERVER_PATH="$<TARGET_FILE:vwserver>"
  VWBOTS_PATH="$<TARGET_FILE:vwbots>")
add_dependencies(vw_region_tests vwserver vwbots)
gtest_discover_tests(vw_region_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 120 LABELS region)
# docs/OPERATIONS.md "Starting three regions by hand", its blocks run as written (exit 77: no
# nats-server); it needs vwserver and vwclient, built with vw_region_tests.
add_dependencies(vw_region_tests vwclient)
add_test(NAME regions_walkthrough
  COMMAND ${PROJECT_SOURCE_DIR}/scripts/regions-walkthrough.sh ${PROJECT_BINARY_DIR})
set_tests_properties(regions_walkthrough PROPERTIES LABELS region TIMEOUT 90 SKIP_RETURN_CODE 77)
