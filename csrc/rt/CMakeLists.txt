# nanoscan reference real-time loop (Linux). Configured from the top level with
#   cmake -S . -B build/rt -DNS_BUILD_RT=ON -DNS_RT_GEN_DIR=/path/to/gen -DNS_RT_PREFIX=ns_ctrl
#   cmake --build build/rt --target ns_rt_loop
# where /path/to/gen holds the output of
#   nanoscan export-c controller.json --out /path/to/gen --prefix ns_ctrl [--float32] --sim-stage
# (ns_ctrl.h/.c: the controller; ns_ctrl_stage.h/.c: the simulated stage for --backend sim).
set(NS_RT_GEN_DIR "" CACHE PATH "directory with the generated controller (nanoscan export-c --sim-stage)")
set(NS_RT_PREFIX "ns_ctrl" CACHE STRING "prefix given to nanoscan export-c")

if(NOT CMAKE_SYSTEM_NAME STREQUAL "Linux")
  message(WARNING "csrc/rt is a Linux program (clock_nanosleep, SCHED_FIFO, mlockall); skipped")
  return()
endif()
if(NS_RT_GEN_DIR STREQUAL "" OR NOT EXISTS "${NS_RT_GEN_DIR}/${NS_RT_PREFIX}.c"
   OR NOT EXISTS "${NS_RT_GEN_DIR}/${NS_RT_PREFIX}_stage.c")
  message(WARNING "NS_RT_GEN_DIR must hold ${NS_RT_PREFIX}.c and ${NS_RT_PREFIX}_stage.c "
                  "(nanoscan export-c ... --prefix ${NS_RT_PREFIX} --sim-stage); ns_rt_loop not built")
  return()
endif()

string(TOUPPER "${NS_RT_PREFIX}" NS_RT_PREFIX_UPPER)
add_executable(ns_rt_loop
  ns_rt_loop.c ns_rt_sim.c ns_rt_card.c
  "${NS_RT_GEN_DIR}/${NS_RT_PREFIX}.c" "${NS_RT_GEN_DIR}/${NS_RT_PREFIX}_stage.c")
target_include_directories(ns_rt_loop PRIVATE "${CMAKE_CURRENT_SOURCE_DIR}" "${NS_RT_GEN_DIR}")
target_compile_definitions(ns_rt_loop PRIVATE
  NS_RT_PREFIX=${NS_RT_PREFIX} NS_RT_PREFIX_UPPER=${NS_RT_PREFIX_UPPER}
  "NS_RT_HEADER=\"${NS_RT_PREFIX}.h\"" "NS_RT_STAGE_HEADER=\"${NS_RT_PREFIX}_stage.h\"")
target_link_libraries(ns_rt_loop PRIVATE nanoscan_core)
if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(ns_rt_loop PRIVATE -O2 -Werror)
endif()
