# The thin client. Links the geometry core (the math) and the protocol core, never the Embree world.
find_path(VW_STB_INCLUDE_DIR stb_image_write.h PATH_SUFFIXES stb REQUIRED)
find_package(Threads REQUIRED)

# vw_client: the client's own matrices, the software renderer, the interpolation buffer, the
# protocol session (pure) and its transport (src/connection.cpp, the only file with Asio).
file(GLOB VW_CLIENT_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
add_library(vw_client STATIC ${VW_CLIENT_SOURCES})
target_include_directories(vw_client PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_include_directories(vw_client SYSTEM PUBLIC ${VW_STB_INCLUDE_DIR})
target_link_libraries(vw_client PUBLIC vw_geometry vw_net vw_schema Threads::Threads
  PRIVATE nlohmann_json::nlohmann_json vw_options)
# Standalone Asio (header-only), in src/connection.cpp only.
target_compile_definitions(vw_client PRIVATE ASIO_STANDALONE ASIO_NO_DEPRECATED)

# vwclient: a thin client's tools.
file(GLOB VWCLIENT_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/tools/*.cpp)
add_executable(vwclient ${VWCLIENT_SOURCES})
target_link_libraries(vwclient PRIVATE vw_client vw_geometry vw_cli vw_options)

# vwbots: many scripted clients in one process, for load tests.
file(GLOB VWBOTS_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/bots/*.cpp)
add_executable(vwbots ${VWBOTS_SOURCES})
target_link_libraries(vwbots PRIVATE vw_client vw_geometry vw_cli CLI11::CLI11 vw_options)
