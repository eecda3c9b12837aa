cmake_minimum_required(VERSION 3.22)
project(hygipo VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
option(HYGIPO_NATIVE "Compile for the build machine's CPU (-march=native)" ON)
option(HYGIPO_BUILD_TESTS "Build the GoogleTest suite" ON)
option(HYGIPO_BUILD_BENCH "Build the Google Benchmark programs" ON)
set(HYGIPO_PYTHON "python3" CACHE STRING "Python interpreter with matplotlib, used for plots")
option(HYGIPO_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer (CI)" OFF)

find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(nlohmann_json 3.10 REQUIRED)
find_package(proxsuite REQUIRED COMPONENTS proxsuite)
find_package(OpenMP REQUIRED)
find_package(CLI11 REQUIRED)
find_library(OPENBLAS_LIBRARY NAMES openblas REQUIRED)
# Linked through a target name, not the path, so that the installed package's export refers to
# hygipo::OpenBLAS, which cmake/hygipoConfig.cmake.in finds again on the consumer's machine.
add_library(hygipo::OpenBLAS UNKNOWN IMPORTED)
set_target_properties(hygipo::OpenBLAS PROPERTIES IMPORTED_LOCATION "${OPENBLAS_LIBRARY}")

add_compile_options(-Wall -Wextra -Wno-unused-parameter)
# No floating-point contraction (a*b + c fused into one FMA where the compiler chooses): with it,
# GCC's default for GNU C++, whether a product is fused depends on inlining and scheduling, which
# change with code that is unrelated to the arithmetic. A template instantiated in two
# translation units (Eigen's product kernels) then compiles to different roundings in each, and
# the linker keeps whichever copy it meets first, so an edit to one file moved results of
# another at roundoff (docs/benchmarks.md, "Session 12"). Without contraction the rounding of
# every scalar expression is the one the source states; Eigen's explicit FMA packets (pmadd) are
# unaffected. It is part of the package's interface below for the same reason.
set(HYGIPO_FP_FLAGS -ffp-contract=off)
add_compile_options(${HYGIPO_FP_FLAGS})
if(HYGIPO_NATIVE)
  add_compile_options(-march=native)
endif()
if(HYGIPO_SANITIZE)
  # UBSan aborts on the first report (no recovery), so a sanitized test fails instead of
  # printing a warning nobody reads.
  set(HYGIPO_SANITIZER_FLAGS -fsanitize=address,undefined -fno-sanitize-recover=all
      -fno-omit-frame-pointer)
  add_compile_options(${HYGIPO_SANITIZER_FLAGS})
  add_link_options(${HYGIPO_SANITIZER_FLAGS})
endif()

# The algorithm (paper Sec. III): no files, no processes, no JSON.
add_library(hygipo_core
  core/src/task.cpp core/src/model_system.cpp core/src/linear_model.cpp core/src/mlp_policy.cpp
  core/src/lifted.cpp core/src/qp.cpp core/src/qp_low_rank.cpp core/src/qp/subset_cholesky.cpp core/src/qp/row_candidates.cpp
  core/src/qp/box_pass.cpp core/src/qp/dual_active_set.cpp core/src/qp/block_phase.cpp
  core/src/qp/nonnegative_qp.cpp
  core/src/blas.cpp core/src/learner.cpp core/src/residual_correction.cpp
  core/src/trust_region.cpp core/src/summary.cpp core/src/update_stages.cpp
  core/src/settings_fields.cpp core/src/experiment.cpp)
target_include_directories(hygipo_core PUBLIC core/include)
target_link_libraries(hygipo_core PUBLIC Eigen3::Eigen
  PRIVATE OpenMP::OpenMP_CXX hygipo::OpenBLAS)
set_target_properties(hygipo_core PROPERTIES POSITION_INDEPENDENT_CODE ON)
target_compile_definitions(hygipo_core PUBLIC EIGEN_DONT_PARALLELIZE EIGEN_STACK_ALLOCATION_LIMIT=1048576)

# I/O apart from the algorithm: JSON files and settings as JSON, policy files, checkpoints and
# run outputs, and the external-process transport (a real system behind a pipe).
add_library(hygipo_io io/src/io.cpp io/src/settings_json.cpp io/src/policy_file.cpp
  io/src/run_output.cpp io/src/run_summary.cpp io/src/external_system.cpp
  io/src/generated_model.cpp io/src/qp_export.cpp)
target_include_directories(hygipo_io PUBLIC io/include)
target_link_libraries(hygipo_io PUBLIC hygipo_core nlohmann_json::nlohmann_json PRIVATE ${CMAKE_DL_LIBS})
set_target_properties(hygipo_io PROPERTIES POSITION_INDEPENDENT_CODE ON)

add_library(hygipo_quadcopter quadcopter/src/benchmark.cpp quadcopter/src/config.cpp
  quadcopter/src/hardware_sim.cpp)
target_include_directories(hygipo_quadcopter PUBLIC quadcopter/include)
target_link_libraries(hygipo_quadcopter PUBLIC hygipo_io)
set_target_properties(hygipo_quadcopter PROPERTIES POSITION_INDEPENDENT_CODE ON)

# The tool's commands as a library: the CLI (apps/main.cpp) and the Python module run the same code.
add_library(hygipo_tool tool/src/train.cpp tool/src/run_dir.cpp tool/src/export.cpp tool/src/serve.cpp
  tool/src/trial_loop.cpp tool/src/user_run.cpp)
target_include_directories(hygipo_tool PUBLIC tool/include)
target_link_libraries(hygipo_tool PUBLIC hygipo_quadcopter PRIVATE OpenMP::OpenMP_CXX)
target_compile_definitions(hygipo_tool PRIVATE
  HYGIPO_PYTHON="${HYGIPO_PYTHON}"
  HYGIPO_PLOT_SCRIPT="${CMAKE_CURRENT_SOURCE_DIR}/python/plot_results.py")
set_target_properties(hygipo_tool PROPERTIES POSITION_INDEPENDENT_CODE ON)

add_executable(hygipo apps/main.cpp)
target_link_libraries(hygipo PRIVATE hygipo_tool CLI11::CLI11)

# Python module hygipo._core, built next to the package sources (python/hygipo) so that the
# project's virtualenv imports it from the checkout (scripts/setup.sh registers python/).
option(HYGIPO_BUILD_PYTHON "Build the Python module hygipo._core" ON)
if(HYGIPO_BUILD_PYTHON)
  find_package(Python COMPONENTS Interpreter Development.Module REQUIRED)
  # pybind11 from the interpreter's environment (python/requirements.txt pins it): Debian 12's
  # pybind11 2.10 reads NumPy 2's array descriptors wrongly and crashes the module under NumPy 2
  # (e.g. in crazyflow's environment); 2.12 and later handle NumPy 1 and 2 at run time.
  if(NOT DEFINED pybind11_DIR OR pybind11_DIR MATCHES "^/usr/")
    execute_process(COMMAND "${Python_EXECUTABLE}" -m pybind11 --cmakedir
      OUTPUT_VARIABLE hygipo_pybind11_dir OUTPUT_STRIP_TRAILING_WHITESPACE
      RESULT_VARIABLE hygipo_pybind11_rc ERROR_QUIET)
    if(hygipo_pybind11_rc EQUAL 0)
      set(pybind11_DIR "${hygipo_pybind11_dir}" CACHE PATH "pybind11's CMake directory" FORCE)
    endif()
  endif()
  find_package(pybind11 CONFIG REQUIRED)
  if(pybind11_VERSION VERSION_LESS 2.12)
    message(FATAL_ERROR "pybind11 ${pybind11_VERSION} (${pybind11_DIR}) cannot build a module "
      "that works under NumPy 2. Install python/requirements.txt into ${Python_EXECUTABLE}'s "
      "environment (scripts/setup.sh does) or pass -Dpybind11_DIR=<pybind11 >= 2.12>/share/cmake/pybind11.")
  endif()
  pybind11_add_module(_core NO_EXTRAS python/src/bindings.cpp python/src/user_bindings.cpp
  python/src/qp_bindings.cpp)
  target_link_libraries(_core PRIVATE hygipo_tool)
  set_target_properties(_core PROPERTIES LIBRARY_OUTPUT_DIRECTORY
    "${CMAKE_CURRENT_SOURCE_DIR}/python/hygipo")
endif()

if(HYGIPO_BUILD_TESTS)
  enable_testing()
  find_package(GTest REQUIRED)
  add_executable(hygipo_tests
    tests/test_quadcopter.cpp tests/test_mlp.cpp tests/test_lifted.cpp tests/test_qp.cpp
    tests/test_core_generic.cpp tests/test_learning.cpp tests/test_config.cpp
    tests/test_export.cpp tests/test_hardware_sim.cpp tests/test_external.cpp tests/test_formats.cpp
    tests/test_input_json.cpp tests/test_input_policy.cpp tests/test_run_dir.cpp
    tests/test_residual_correction.cpp)
  target_link_libraries(hygipo_tests PRIVATE hygipo_tool proxsuite::proxsuite GTest::gtest_main)
  # Internal kernels (core/src/*_kernel.hpp) are tested directly.
  target_include_directories(hygipo_tests PRIVATE core/src)
  target_compile_definitions(hygipo_tests PRIVATE
    HYGIPO_BINARY="$<TARGET_FILE:hygipo>"
    HYGIPO_SOURCE_DIR="${CMAKE_CURRENT_SOURCE_DIR}")
  add_dependencies(hygipo_tests hygipo)
  include(GoogleTest)
  gtest_discover_tests(hygipo_tests DISCOVERY_TIMEOUT 60)
  # Heap-allocation counting (malloc and operator new interposed): their own executables;
  # not under the sanitizers, which own the allocator.
  if(NOT HYGIPO_SANITIZE)
    add_executable(hygipo_update_alloc_tests tests/test_update_alloc.cpp tests/alloc_counter.cpp)
    target_link_libraries(hygipo_update_alloc_tests PRIVATE hygipo_quadcopter GTest::gtest_main)
    gtest_discover_tests(hygipo_update_alloc_tests DISCOVERY_TIMEOUT 60)
    add_executable(hygipo_alloc_tests tests/test_qp_alloc.cpp tests/alloc_counter.cpp)
    target_link_libraries(hygipo_alloc_tests PRIVATE hygipo_core GTest::gtest_main)
    gtest_discover_tests(hygipo_alloc_tests DISCOVERY_TIMEOUT 60)
  endif()

  # Seeded random mutation of policy files, configs and checkpoints through their readers
  # (tests/fuzz/fuzz_readers.cpp): each must accept the input or throw InputError.
  add_executable(hygipo_fuzz_readers tests/fuzz/fuzz_readers.cpp)
  target_link_libraries(hygipo_fuzz_readers PRIVATE hygipo_tool)
  target_compile_definitions(hygipo_fuzz_readers PRIVATE
    HYGIPO_SOURCE_DIR="${CMAKE_CURRENT_SOURCE_DIR}")
  set(HYGIPO_FUZZ_SECONDS 5 CACHE STRING "Wall-time budget of each fuzz test")
  foreach(reader json policy config checkpoint)
    add_test(NAME fuzz_${reader}
      COMMAND hygipo_fuzz_readers --reader ${reader} --seconds ${HYGIPO_FUZZ_SECONDS}
              --seed 1 --crash-dir ${CMAKE_CURRENT_BINARY_DIR}/fuzz_failures)
    set_tests_properties(fuzz_${reader} PROPERTIES TIMEOUT 300)
  endforeach()
  if(HYGIPO_BUILD_PYTHON)
    add_test(NAME python_tests
      COMMAND ${Python_EXECUTABLE} -m pytest -q -p no:cacheprovider ${CMAKE_CURRENT_SOURCE_DIR}/tests/python)
    set_tests_properties(python_tests PROPERTIES
      ENVIRONMENT "HYGIPO_BINARY=$<TARGET_FILE:hygipo>;PYTHONPATH=${CMAKE_CURRENT_SOURCE_DIR}/python;OMP_NUM_THREADS=1"
      TIMEOUT 900)
    add_test(NAME bridge_tests
      COMMAND ${Python_EXECUTABLE} -m pytest -q -p no:cacheprovider ${CMAKE_CURRENT_SOURCE_DIR}/bridge/tests)
    set_tests_properties(bridge_tests PROPERTIES
      ENVIRONMENT "PYTHONPATH=${CMAKE_CURRENT_SOURCE_DIR}/python:${CMAKE_CURRENT_SOURCE_DIR}/bridge;OMP_NUM_THREADS=1"
      TIMEOUT 300)
  endif()
  # The installed package from an outside project: cmake --install into build/stage, then
  # examples/pendulum configured with find_package(hygipo), built and run (it must learn).
  add_test(NAME example_outside_project
    COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/tests/example_outside_project.sh ${CMAKE_COMMAND}
            ${CMAKE_CURRENT_BINARY_DIR} ${CMAKE_CURRENT_SOURCE_DIR} ${CMAKE_GENERATOR}
            ${CMAKE_CXX_COMPILER} ${Eigen3_DIR} ${nlohmann_json_DIR})
  set_tests_properties(example_outside_project PROPERTIES TIMEOUT 900)
endif()

if(HYGIPO_BUILD_BENCH)
  find_package(benchmark REQUIRED)
  add_executable(hygipo_bench bench/bench_update.cpp)
  target_link_libraries(hygipo_bench PRIVATE hygipo_quadcopter benchmark::benchmark)
  # Exported update QPs solved again as the learner solves them (docs/benchmarks.md).
  add_executable(hygipo_qp_replay bench/qp_replay.cpp)
  target_link_libraries(hygipo_qp_replay PRIVATE hygipo_core nlohmann_json::nlohmann_json)
endif()

# ---------------------------------------------------------------------------------------------
# Installed C++ package: `cmake --install build --prefix P` puts the public headers of core/ and
# io/ (not core/src's internal ones), the static libraries and a CMake config in P, so that an
# outside project does find_package(hygipo 0.1) and links hygipo::core (and hygipo::io).
# examples/pendulum is such a project; the test example_outside_project builds it against a
# staging install.
# ---------------------------------------------------------------------------------------------
include(GNUInstallDirs)
include(CMakePackageConfigHelpers)
set(HYGIPO_INSTALL_CMAKEDIR "${CMAKE_INSTALL_LIBDIR}/cmake/hygipo")

add_library(hygipo::core ALIAS hygipo_core)
add_library(hygipo::io ALIAS hygipo_io)
set_target_properties(hygipo_core PROPERTIES EXPORT_NAME core)
set_target_properties(hygipo_io PROPERTIES EXPORT_NAME io)
# install(EXPORT) refuses source-tree paths in usage requirements, so the include directories
# the libraries publish are restated per interface here (their own compile keeps core/include,
# io/include from the target_include_directories above).
set_target_properties(hygipo_core PROPERTIES INTERFACE_INCLUDE_DIRECTORIES
  "$<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/core/include>;$<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>")
set_target_properties(hygipo_io PROPERTIES INTERFACE_INCLUDE_DIRECTORIES
  "$<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/io/include>;$<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>")
target_compile_features(hygipo_core INTERFACE cxx_std_20)
# ABI of the Eigen objects that cross the library boundary: -march=native on an AVX-512 machine
# gives EIGEN_MAX_ALIGN_BYTES = 64 and Eigen's own aligned allocator, without it 16 and plain
# malloc, so a VectorXd allocated in hygipo_core and freed in a consumer compiled without the
# flag is freed with the wrong function. The consumer therefore compiles with the library's
# instruction set (in-tree targets get it from add_compile_options above).
if(HYGIPO_NATIVE)
  target_compile_options(hygipo_core INTERFACE $<INSTALL_INTERFACE:-march=native>)
endif()
# A consumer that instantiates the same Eigen templates with contraction would otherwise hand
# the linker a differently rounded copy of a kernel that hygipo_core also calls.
target_compile_options(hygipo_core INTERFACE "$<INSTALL_INTERFACE:${HYGIPO_FP_FLAGS}>")
# A sanitized static library needs the sanitizer runtimes at the consumer's link, and the
# consumer's compile needs -fsanitize=address too: under __SANITIZE_ADDRESS__ Eigen stops
# trusting glibc's 16-byte malloc alignment and switches to its own aligned allocator, the same
# allocator mismatch as above.
if(HYGIPO_SANITIZE)
  target_compile_options(hygipo_core INTERFACE "$<INSTALL_INTERFACE:${HYGIPO_SANITIZER_FLAGS}>")
  target_link_options(hygipo_core INTERFACE "$<INSTALL_INTERFACE:${HYGIPO_SANITIZER_FLAGS}>")
endif()

install(TARGETS hygipo_core hygipo_io EXPORT hygipoTargets
  ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR}
  LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR})
install(DIRECTORY core/include/ io/include/ DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}
  FILES_MATCHING PATTERN "*.hpp")
install(EXPORT hygipoTargets NAMESPACE hygipo:: FILE hygipoTargets.cmake
  DESTINATION ${HYGIPO_INSTALL_CMAKEDIR})
configure_package_config_file(cmake/hygipoConfig.cmake.in
  "${CMAKE_CURRENT_BINARY_DIR}/hygipoConfig.cmake"
  INSTALL_DESTINATION ${HYGIPO_INSTALL_CMAKEDIR})
# 0.x: a minor version may break the API, so 0.1 accepts 0.1.* only.
write_basic_package_version_file("${CMAKE_CURRENT_BINARY_DIR}/hygipoConfigVersion.cmake"
  VERSION ${PROJECT_VERSION} COMPATIBILITY SameMinorVersion)
install(FILES "${CMAKE_CURRENT_BINARY_DIR}/hygipoConfig.cmake"
  "${CMAKE_CURRENT_BINARY_DIR}/hygipoConfigVersion.cmake"
  DESTINATION ${HYGIPO_INSTALL_CMAKEDIR})
