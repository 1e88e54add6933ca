# SPDX-License-Identifier: GPL-3.0-or-later
cmake_minimum_required(VERSION 3.20)
project(viscera VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

option(VISCERA_TESTS "Build the C++ tests" ON)
option(VISCERA_PYTHON "Build the Python module" ON)
# sanitizers for every target of this project (core, mesh, tests, example, the Python module and
# nanobind's static library): "" (none), "address,undefined" or "thread" (see `make test-asan`, `make test-tsan`).
# The runtime is linked dynamically (g++'s default), so the Python module runs in an uninstrumented
# python only with the runtime preloaded (LD_PRELOAD).
set(VISCERA_SANITIZE "" CACHE STRING "Sanitizers: empty, address,undefined, or thread")
set_property(CACHE VISCERA_SANITIZE PROPERTY STRINGS "" "address,undefined" "thread")
if(VISCERA_SANITIZE)
  if(NOT VISCERA_SANITIZE MATCHES "^(address|undefined|address,undefined|undefined,address|thread)$")
    message(FATAL_ERROR "VISCERA_SANITIZE=${VISCERA_SANITIZE}: use address,undefined or thread")
  endif()
  # -g1: line tables, all a report's stack needs (full -g made the CGAL files 40 % slower to build)
  add_compile_options(-fsanitize=${VISCERA_SANITIZE} -fno-omit-frame-pointer -g1)
  if(VISCERA_SANITIZE MATCHES "undefined")
    add_compile_options(-fno-sanitize-recover=undefined)  # a UBSan finding ends the program
    # UBSan's checks inlined through CGAL's Mesh_3 and triangulation templates were most of the CI's
    # sanitizer build (surface_mesh.cpp alone: 300 s with them, 170 s with ASan only, against 5 min
    # for everything else): the files that are mostly calls into CGAL (the surface mesher, the
    # symmetric meshes, the refinement benchmark) get ASan only; the live mesh, whose own index
    # arithmetic is most of it, keeps both
    set_source_files_properties(src/mesh/surface_mesh.cpp src/mesh/meshes.cpp src/mesh/refine_benchmark.cpp
                                PROPERTIES COMPILE_OPTIONS "-fno-sanitize=undefined")
  endif()
  add_link_options(-fsanitize=${VISCERA_SANITIZE})
endif()

# libFuzzer targets (fuzz/): clang only, in a build folder of their own (see `make fuzz`); every
# target is instrumented for coverage, AddressSanitizer and UndefinedBehaviorSanitizer
option(VISCERA_FUZZ "Build the libFuzzer targets (clang)" OFF)
if(VISCERA_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
    message(FATAL_ERROR "VISCERA_FUZZ needs clang (CMAKE_CXX_COMPILER=clang++), not ${CMAKE_CXX_COMPILER_ID}")
  endif()
  add_compile_options(-fsanitize=fuzzer-no-link,address,undefined -fno-sanitize-recover=undefined -g1)
  add_link_options(-fsanitize=address,undefined)
endif()

# Eigen first, as a target (CGAL's own module would define an old-style lookup)
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(CGAL REQUIRED)

add_compile_options(-Wall -Wextra)

# core: model, state, rules, forces, integrators, the step loop (no CGAL, no I/O)
add_library(viscera_core STATIC
  src/core/adjacency.cpp
  src/core/tet_mesh.cpp
  src/core/quality.cpp
  src/core/model.cpp
  src/core/tet_fit.cpp
  src/core/state.cpp
  src/core/change.cpp
  src/core/renumber.cpp
  src/core/step.cpp
  src/core/tet_forces.cpp
  src/core/tet_forces_avx2.cpp
  src/sim/simulate.cpp)
target_include_directories(viscera_core PUBLIC include)
target_link_libraries(viscera_core PUBLIC Eigen3::Eigen)
# the step's tet forces: a 4-lane kernel compiled for AVX2 + FMA in a unit of its own, run only where
# the processor has both (chosen at start-up, src/core/tet_forces.cpp); everything else stays at the
# target's baseline (SSE2 on x86-64)
include(CheckCXXCompilerFlag)
check_cxx_compiler_flag(-mavx2 VISCERA_CXX_HAS_MAVX2)
check_cxx_compiler_flag(-mfma VISCERA_CXX_HAS_MFMA)
if(CMAKE_SYSTEM_PROCESSOR MATCHES "^(x86_64|AMD64|amd64)$" AND VISCERA_CXX_HAS_MAVX2 AND VISCERA_CXX_HAS_MFMA
   AND CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  set_source_files_properties(src/core/tet_forces_avx2.cpp PROPERTIES COMPILE_OPTIONS "-mavx2;-mfma")
  target_compile_definitions(viscera_core PRIVATE VISCERA_AVX2_KERNEL)
endif()

# mesh: generated meshes, surface meshing (Mesh_3) and the live Delaunay mesh; the only CGAL user
# (surface_mesh.cpp holds Mesh_3: about a minute and 3.4 GB to compile, so it is a unit of its own)
add_library(viscera_mesh STATIC src/mesh/meshes.cpp src/mesh/surface_mesh.cpp src/mesh/live_mesh.cpp src/mesh/multires.cpp
            src/mesh/refine_benchmark.cpp)
target_link_libraries(viscera_mesh PUBLIC viscera_core PRIVATE CGAL::CGAL)

# collide: tools (oriented boxes, poses, trajectories), exact box-triangle queries, the surface tree
# refitted to the deforming tissue, and the contact response. No CGAL: the mesh layer reaches it only
# through change records.
file(GLOB VISCERA_COLLIDE_SOURCES CONFIGURE_DEPENDS src/collide/*.cpp)
add_library(viscera_collide STATIC ${VISCERA_COLLIDE_SOURCES})
target_link_libraries(viscera_collide PUBLIC viscera_core)

# sim: the loops over a tissue and a tool: the split step (collide, then relax) and the refinement at
# the tool (on the live mesh)
add_library(viscera_sim STATIC src/sim/interaction.cpp src/sim/tool_refinement.cpp src/sim/contact_loop.cpp)
target_link_libraries(viscera_sim PUBLIC viscera_collide viscera_mesh)

# small programs embedding the core: the block sagging; a probe pressed into it while the mesh refines
add_executable(viscera_example_block examples/block.cpp)
target_link_libraries(viscera_example_block PRIVATE viscera_core viscera_mesh)
add_executable(viscera_example_probe examples/probe.cpp)
target_link_libraries(viscera_example_probe PRIVATE viscera_sim)

if(VISCERA_PYTHON)
  find_package(Python 3.10 COMPONENTS Interpreter Development.Module REQUIRED)
  execute_process(COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
                  OUTPUT_STRIP_TRAILING_WHITESPACE OUTPUT_VARIABLE nanobind_ROOT)
  find_package(nanobind CONFIG REQUIRED)
  nanobind_add_module(_viscera NB_STATIC src/python/bindings.cpp src/python/bind_surface.cpp src/python/bind_multires.cpp
                    src/python/bind_collide.cpp)
  target_link_libraries(_viscera PRIVATE viscera_core viscera_mesh viscera_collide viscera_sim)
  install(TARGETS _viscera LIBRARY DESTINATION viscera)
  if(NOT VISCERA_SANITIZE)  # stubgen imports the module, which a sanitized build cannot without LD_PRELOAD
    nanobind_add_stub(_viscera_stub MODULE _viscera OUTPUT _viscera.pyi
                      PYTHON_PATH $<TARGET_FILE_DIR:_viscera> DEPENDS _viscera)
    install(FILES ${CMAKE_CURRENT_BINARY_DIR}/_viscera.pyi DESTINATION viscera)
  endif()
endif()

if(VISCERA_FUZZ)
  add_executable(viscera_model_fuzzer fuzz/model_fuzzer.cpp)
  target_link_libraries(viscera_model_fuzzer PRIVATE viscera_core)
  target_link_options(viscera_model_fuzzer PRIVATE -fsanitize=fuzzer)
  # the live mesh and its policies, built from their sources without Mesh_3 (surface_mesh.cpp), which
  # the target does not need and which takes minutes to compile instrumented
  add_executable(viscera_multires_fuzzer fuzz/multires_fuzzer.cpp src/mesh/meshes.cpp src/mesh/live_mesh.cpp
                 src/mesh/multires.cpp)
  target_link_libraries(viscera_multires_fuzzer PRIVATE viscera_core CGAL::CGAL)
  target_link_options(viscera_multires_fuzzer PRIVATE -fsanitize=fuzzer)
endif()

if(VISCERA_TESTS)
  find_package(GTest REQUIRED)
  enable_testing()
  file(GLOB VISCERA_TEST_SOURCES CONFIGURE_DEPENDS tests/cpp/*_test.cpp)
  add_executable(viscera_tests ${VISCERA_TEST_SOURCES})
  target_link_libraries(viscera_tests PRIVATE viscera_core viscera_mesh viscera_collide viscera_sim GTest::gtest GTest::gtest_main)
  if(VISCERA_SANITIZE)  # the property tests check their invariants less often (each check recomputes everything)
    target_compile_definitions(viscera_tests PRIVATE VISCERA_SANITIZED=1)
  endif()
  include(GoogleTest)
  gtest_discover_tests(viscera_tests DISCOVERY_TIMEOUT 60)
  add_test(NAME example_block COMMAND viscera_example_block)
  add_test(NAME example_probe COMMAND viscera_example_probe)
endif()
