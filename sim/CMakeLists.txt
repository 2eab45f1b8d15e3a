# vw_geometry: the seed chapter's math and meshes. GLM only: no Embree, no sockets, no clocks.
file(GLOB VW_GEOMETRY_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/geometry/*.cpp)
add_library(vw_geometry STATIC ${VW_GEOMETRY_SOURCES})
target_include_directories(vw_geometry PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(vw_geometry PUBLIC glm::glm PRIVATE vw_options)
target_compile_definitions(vw_geometry PUBLIC GLM_FORCE_XYZW_ONLY)

# vw_meshio: OBJ and glTF 2.0 files into vw_geometry meshes (tinygltf lives only here).
file(GLOB VW_MESHIO_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/meshio/*.cpp)
add_library(vw_meshio STATIC ${VW_MESHIO_SOURCES})
target_include_directories(vw_meshio PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(vw_meshio PUBLIC vw_geometry PRIVATE vw_options TinyGLTF::TinyGLTF
  nlohmann_json::nlohmann_json)

# vw_world: stationary and movable models on Embree, queries, and the rigid-body simulation.
# Still no sockets, clocks or threads of its own (Embree's builder threads are capped by WorldDef).
find_package(embree 3 CONFIG REQUIRED)
file(GLOB VW_WORLD_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/world/*.cpp)
add_library(vw_world STATIC ${VW_WORLD_SOURCES})
target_include_directories(vw_world PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include
  PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src/world)
target_link_libraries(vw_world PUBLIC vw_geometry vw_meshio PRIVATE embree
  nlohmann_json::nlohmann_json vw_options)

# vwsim: the offline command-line tool over the geometry core (and, later, the world).
file(GLOB VWSIM_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/tools/*.cpp)
add_executable(vwsim ${VWSIM_SOURCES})
target_link_libraries(vwsim PRIVATE vw_world vw_workers vw_cli vw_options)  # vw_workers: server/

# vw_cli: what the command-line tools share: parsing "a,b,c" arguments and printing JSON numbers.
add_library(vw_cli STATIC ${CMAKE_CURRENT_SOURCE_DIR}/cli/cli_util.cpp)
target_include_directories(vw_cli PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/cli)
target_link_libraries(vw_cli PUBLIC vw_geometry nlohmann_json::nlohmann_json PRIVATE vw_options)
