# vw_net: the protocol core, pure bytes and time (no sockets, no clocks): framing,
# verification, sealed datagrams, the pose encoding, snapshot deltas. Shared by server and client.
find_package(PkgConfig REQUIRED)
pkg_check_modules(SODIUM REQUIRED IMPORTED_TARGET libsodium)
file(GLOB VW_NET_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
if(VW_NET_SOURCES)
  add_library(vw_net STATIC ${VW_NET_SOURCES})
  target_include_directories(vw_net PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
  target_link_libraries(vw_net PUBLIC vw_schema vw_geometry PRIVATE PkgConfig::SODIUM vw_options)
endif()
