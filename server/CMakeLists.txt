# vw_server: the authoritative server. Everything but src/network.cpp is pure (no Asio): the
# sessions, authority and tick logic are tested without sockets.
find_package(Threads REQUIRED)
find_package(SQLite3 REQUIRED)  # persistence.cpp (CMake's FindSQLite3)
# Regions talk over NATS (libnats-dev). Debian's cnats CMake config names a static library the
# package does not ship, so find_package(cnats) fails there: pkg-config finds it instead.
find_package(PkgConfig REQUIRED)
pkg_check_modules(NATS REQUIRED IMPORTED_TARGET libnats)
file(GLOB VW_SERVER_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp
  ${CMAKE_CURRENT_SOURCE_DIR}/src/region/*.cpp)
# vw_workers: the worker pool alone (the tick's per-client work, the step's jobs through
# vw::sim::JobRunner), for vwserver and for vwsim run --threads.
list(REMOVE_ITEM VW_SERVER_SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/src/workers.cpp)
add_library(vw_workers STATIC ${CMAKE_CURRENT_SOURCE_DIR}/src/workers.cpp)
target_include_directories(vw_workers PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(vw_workers PUBLIC vw_world Threads::Threads)
add_library(vw_server STATIC ${VW_SERVER_SOURCES})
target_include_directories(vw_server PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(vw_server PUBLIC vw_world vw_workers vw_net spdlog::spdlog Threads::Threads
  PRIVATE CLI11::CLI11 SQLite::SQLite3 PkgConfig::NATS nlohmann_json::nlohmann_json vw_options)
# Standalone Asio (header-only), in network.cpp only.
target_compile_definitions(vw_server PRIVATE ASIO_STANDALONE ASIO_NO_DEPRECATED)

# vwserver: the executable.
add_executable(vwserver ${CMAKE_CURRENT_SOURCE_DIR}/main.cpp)
target_link_libraries(vwserver PRIVATE vw_server vw_options)

# vwtoken: a backend's part on the command line (keys and connect tokens); protocol core only.
add_executable(vwtoken ${CMAKE_CURRENT_SOURCE_DIR}/tools/vwtoken.cpp)
target_link_libraries(vwtoken PRIVATE vw_net CLI11::CLI11 vw_options)
