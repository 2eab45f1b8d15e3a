# vwclient: a thin client's tools. Links the geometry core (the math), never the Embree world.
file(GLOB VWCLIENT_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/tools/*.cpp)
add_executable(vwclient ${VWCLIENT_SOURCES})
target_link_libraries(vwclient PRIVATE vw_geometry vw_cli vw_options)
