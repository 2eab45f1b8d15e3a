# The web client (client/web): TypeScript bundled by esbuild through npm, FlatBuffers TypeScript
# generated from schema/vw.fbs by the same flatc as the C++ headers. The bundle goes into `web`
# beside vwserver (build/<preset>/server/web), where vwserver finds it (--web-root elsewhere).
find_program(VW_NPM npm)
find_program(VW_NODE node)
if(VW_NPM AND VW_NODE)
  set(VW_WEB_DEFAULT ON)
else()
  set(VW_WEB_DEFAULT OFF)
endif()
option(VW_WEB "Build the web client through npm (ON when npm and node are found)" ${VW_WEB_DEFAULT})
if(NOT VW_WEB)
  message(STATUS "vworld: the web client is not built (VW_WEB=OFF; needs node and npm: "
    "scripts/install-deps.sh installs them)")
  return()
endif()
if(NOT VW_NPM OR NOT VW_NODE)
  message(FATAL_ERROR "VW_WEB=ON needs node and npm on PATH (scripts/install-deps.sh), or "
    "configure with -DVW_WEB=OFF")
endif()

set(VW_WEB_DIR ${CMAKE_CURRENT_SOURCE_DIR})
set(VW_WEB_OUT ${PROJECT_BINARY_DIR}/server/web)
set(VW_WEB_STAMP ${CMAKE_CURRENT_BINARY_DIR}/npm-ci.stamp)
# npm ci from the committed lockfile, again whenever it changes.
add_custom_command(
  OUTPUT ${VW_WEB_STAMP}
  COMMAND ${VW_NPM} ci --no-audit --no-fund --loglevel=error
  COMMAND ${CMAKE_COMMAND} -E touch ${VW_WEB_STAMP}
  DEPENDS ${VW_WEB_DIR}/package.json ${VW_WEB_DIR}/package-lock.json
  WORKING_DIRECTORY ${VW_WEB_DIR}
  COMMENT "npm ci (client/web)"
  VERBATIM)
file(GLOB VW_WEB_SOURCES CONFIGURE_DEPENDS ${VW_WEB_DIR}/src/*.ts)
add_custom_command(
  OUTPUT ${VW_WEB_OUT}/vw.js ${VW_WEB_OUT}/index.html ${VW_WEB_DIR}/test/dist/lib.mjs
         ${VW_WEB_DIR}/test/dist/xr_emulator.js
  COMMAND ${CMAKE_COMMAND} -E env FLATC=$<TARGET_FILE:flatbuffers::flatc>
          ${VW_NODE} ${VW_WEB_DIR}/build.mjs ${VW_WEB_OUT}
  DEPENDS ${VW_WEB_STAMP} ${VW_WEB_SOURCES} ${VW_WEB_DIR}/index.html ${VW_WEB_DIR}/build.mjs
          ${VW_WEB_DIR}/test/xr_emulator.mjs
          ${PROJECT_SOURCE_DIR}/schema/vw.fbs flatbuffers::flatc
  WORKING_DIRECTORY ${VW_WEB_DIR}
  COMMENT "esbuild: the web client into ${VW_WEB_OUT}"
  VERBATIM)
add_custom_target(vw_web ALL DEPENDS ${VW_WEB_OUT}/vw.js)

if(VW_BUILD_TESTS)
  # The C++ encoder's vectors for the decoder tests.
  add_executable(vw_web_vectors ${VW_WEB_DIR}/test/vectors.cpp)
  target_link_libraries(vw_web_vectors PRIVATE vw_net vw_options)
  add_dependencies(vw_web vw_web_vectors)
  add_test(NAME web_unit COMMAND ${VW_NODE} --test ${VW_WEB_DIR}/test/decode.test.mjs
    ${VW_WEB_DIR}/test/view.test.mjs ${VW_WEB_DIR}/test/interpolation.test.mjs
    ${VW_WEB_DIR}/test/xr.test.mjs)
  set_tests_properties(web_unit PROPERTIES LABELS web TIMEOUT 120
    ENVIRONMENT "VW_WEB_VECTORS=$<TARGET_FILE:vw_web_vectors>;VWCLIENT=$<TARGET_FILE:vwclient>")
  # Reported, not asserted: the snapshot decode + update cost with 1,000 bodies (docs/PERFORMANCE.md).
  add_custom_target(vw_web_bench
    COMMAND ${CMAKE_COMMAND} -E env VW_WEB_VECTORS=$<TARGET_FILE:vw_web_vectors>
            ${VW_NODE} ${VW_WEB_DIR}/test/bench.mjs
    DEPENDS vw_web vw_web_vectors
    COMMENT "the web client's snapshot cost (client/web/test/bench.mjs)"
    VERBATIM USES_TERMINAL)
  # Reported, not asserted: the page's frame, render and decode cost with 1,000 bodies in
  # headless chromium (docs/PERFORMANCE.md).
  add_custom_target(vw_web_drawbench
    COMMAND ${CMAKE_COMMAND} -E env VWSERVER=$<TARGET_FILE:vwserver> VW_WEB_ROOT=${VW_WEB_OUT}
            ${VW_NODE} ${VW_WEB_DIR}/test/drawbench.mjs
    DEPENDS vw_web vwserver
    COMMENT "the page's draw cost with 1,000 bodies (client/web/test/drawbench.mjs)"
    VERBATIM USES_TERMINAL)
  add_test(NAME web_browser COMMAND ${VW_NODE} ${VW_WEB_DIR}/test/browser.mjs)
  set_tests_properties(web_browser PROPERTIES LABELS web TIMEOUT 180 SKIP_RETURN_CODE 77
    ENVIRONMENT "VWSERVER=$<TARGET_FILE:vwserver>;VW_WEB_ROOT=${VW_WEB_OUT};VW_TEST_WORLD=${VW_WEB_DIR}/test/render_world.json")
  # An emulated headset (npm iwer) in the real page: enter immersive-vr, head and controller
  # poses reach the server, a trigger grabs, carries and lets go.
  add_test(NAME web_xr COMMAND ${VW_NODE} ${VW_WEB_DIR}/test/webxr.mjs)
  set_tests_properties(web_xr PROPERTIES LABELS web TIMEOUT 150 SKIP_RETURN_CODE 77
    ENVIRONMENT "VWSERVER=$<TARGET_FILE:vwserver>;VW_WEB_ROOT=${VW_WEB_OUT};VW_TEST_WORLD=${VW_WEB_DIR}/test/render_world.json")
  # The page walks across a region border (nats-server and two region servers on loopback):
  # redirected, it streams from the second server, its own avatar continuous.
  add_test(NAME web_regions COMMAND ${VW_NODE} ${VW_WEB_DIR}/test/regions.mjs)
  set_tests_properties(web_regions PROPERTIES LABELS "web;region" TIMEOUT 90 SKIP_RETURN_CODE 77
    ENVIRONMENT "VWSERVER=$<TARGET_FILE:vwserver>;VW_WEB_ROOT=${VW_WEB_OUT}")
  # The same on closed servers: the page's connect token, and the one the Redirect carries.
  add_test(NAME web_regions_closed COMMAND ${VW_NODE} ${VW_WEB_DIR}/test/regions.mjs closed)
  set_tests_properties(web_regions_closed PROPERTIES LABELS "web;region" TIMEOUT 90
    SKIP_RETURN_CODE 77
    ENVIRONMENT "VWSERVER=$<TARGET_FILE:vwserver>;VWTOKEN=$<TARGET_FILE:vwtoken>;VW_WEB_ROOT=${VW_WEB_OUT}")
  # The page's server is killed with a standby waiting: the page finds its region again through
  # GET /directory and streams from the standby.
  add_test(NAME web_failover COMMAND ${VW_NODE} ${VW_WEB_DIR}/test/failover.mjs)
  set_tests_properties(web_failover PROPERTIES LABELS "web;region" TIMEOUT 90 SKIP_RETURN_CODE 77
    ENVIRONMENT "VWSERVER=$<TARGET_FILE:vwserver>;VW_WEB_ROOT=${VW_WEB_OUT}")
  # The page throws a ball across the border as OPERATIONS tells a person to: handed to east.
  add_test(NAME web_regions_throw COMMAND ${VW_NODE} ${VW_WEB_DIR}/test/throw.mjs)
  set_tests_properties(web_regions_throw PROPERTIES LABELS "web;region" TIMEOUT 90
    SKIP_RETURN_CODE 77 ENVIRONMENT "VWSERVER=$<TARGET_FILE:vwserver>;VW_WEB_ROOT=${VW_WEB_OUT}")
  add_test(NAME web_crowd COMMAND ${VW_NODE} ${VW_WEB_DIR}/test/crowd.mjs)
  set_tests_properties(web_crowd PROPERTIES LABELS web TIMEOUT 150 SKIP_RETURN_CODE 77
    ENVIRONMENT "VWSERVER=$<TARGET_FILE:vwserver>;VWBOTS=$<TARGET_FILE:vwbots>;VWTOKEN=$<TARGET_FILE:vwtoken>;VW_WEB_ROOT=${VW_WEB_OUT};VW_CROWD_WORLD=${VW_WEB_DIR}/test/crowd_world.json")
  # One browser at a time: each page test drives chromium and one to three servers in real time,
  # and two side by side on 2 cores made their servers drop steps (a thrown ball flew at half its
  # speed, a crossing went 349 ms without a pose).
  set_tests_properties(web_browser web_xr web_regions web_regions_closed web_failover
    web_regions_throw web_crowd PROPERTIES RESOURCE_LOCK chromium)
endif()
