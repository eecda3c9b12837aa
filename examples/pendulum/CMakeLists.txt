# An outside project using the installed hygipo package (see README.md):
#   cmake -S . -B build -DCMAKE_PREFIX_PATH=<hygipo install prefix> && cmake --build build
cmake_minimum_required(VERSION 3.22)
project(hygipo_pendulum LANGUAGES CXX)

if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

# Brings Eigen3, nlohmann_json, OpenMP and OpenBLAS along; hygipo::core carries C++20, the
# Eigen definitions and the instruction-set flags the library was compiled with.
find_package(hygipo 0.1 REQUIRED)

add_executable(pendulum main.cpp)
target_link_libraries(pendulum PRIVATE hygipo::core hygipo::io)
# -Wno-array-bounds: GCC 12 warns about Eigen's AVX-512 packet path when a fixed 2-vector is
# assigned to a dynamic one (a branch that runs only for sizes ≥ 8).
target_compile_options(pendulum PRIVATE -Wall -Wextra -Wno-array-bounds)
