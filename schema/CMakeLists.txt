# Generated at build time from schema/*.fbs by flatc; vw_schema carries the include path.
file(GLOB VW_FBS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.fbs)
set(VW_SCHEMA_OUT ${CMAKE_CURRENT_BINARY_DIR}/generated/vw/schema)
set(VW_SCHEMA_HEADERS "")
foreach(fbs ${VW_FBS})
  get_filename_component(stem ${fbs} NAME_WE)
  set(header ${VW_SCHEMA_OUT}/${stem}_generated.h)
  add_custom_command(
    OUTPUT ${header}
    COMMAND flatbuffers::flatc --cpp --scoped-enums -o ${VW_SCHEMA_OUT} ${fbs}
    DEPENDS ${fbs} flatbuffers::flatc
    COMMENT "flatc ${stem}.fbs"
    VERBATIM)
  list(APPEND VW_SCHEMA_HEADERS ${header})
endforeach()
add_custom_target(vw_schema_gen DEPENDS ${VW_SCHEMA_HEADERS})

add_library(vw_schema INTERFACE)
add_dependencies(vw_schema vw_schema_gen)
target_include_directories(vw_schema INTERFACE ${CMAKE_CURRENT_BINARY_DIR}/generated)
target_link_libraries(vw_schema INTERFACE flatbuffers::flatbuffers)
