# The thin client. Links the geometry core (the math), never the Embree world.
find_path(VW_STB_INCLUDE_DIR stb_image_write.h PATH_SUFFIXES stb REQUIRED)

# vw_client: the client's own matrices, the software renderer and the interpolation buffer.
file(GLOB VW_CLIENT_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
add_library(vw_client STATIC ${VW_CLIENT_SOURCES})
target_include_directories(vw_client PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_include_directories(vw_client SYSTEM PUBLIC ${VW_STB_INCLUDE_DIR})
target_link_libraries(vw_client PUBLIC vw_geometry PRIVATE vw_options)

# vwclient: a thin client's tools.
file(GLOB VWCLIENT_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/tools/*.cpp)
add_executable(vwclient ${VWCLIENT_SOURCES})
target_link_libraries(vwclient PRIVATE vw_client vw_geometry vw_cli vw_options)
