cmake_minimum_required(VERSION 3.18)

# The version below is the single source of truth: pyproject.toml reads it with a
# regex (scikit-build-core), CMake writes it into sasse/version.hpp, and the
# Python package reports it from the compiled extension.
project(sasse VERSION 0.2.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)

option(SASSE_NATIVE "Compile everything with -march=native (not portable)" OFF)
option(SASSE_SIMD_DISPATCH "Build AVX2/FMA/F16C kernels chosen at run time by CPUID" ON)
if(DEFINED SKBUILD)
  set(_sasse_py_default ON)
else()
  set(_sasse_py_default OFF)
endif()
option(SASSE_BUILD_PYTHON "Build the pybind11 extension sasse._core" ${_sasse_py_default})
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

list(APPEND CMAKE_MODULE_PATH ${CMAKE_CURRENT_SOURCE_DIR}/cpp/cmake)
include(SasseEigen)        # sasse_find_eigen(): find_package(Eigen3), falling back to cmeel-eigen
sasse_find_eigen()
if(NOT TARGET Eigen3::Eigen)
  message(FATAL_ERROR
    "sasse needs Eigen >= 3.3. Install a system Eigen (e.g. apt install libeigen3-dev) "
    "or `pip install cmeel-eigen`, or pass -DEigen3_DIR=<dir with Eigen3Config.cmake>.")
endif()
message(STATUS "sasse: Eigen ${Eigen3_VERSION} from ${Eigen3_DIR}")
include(SasseFlags)        # sasse_target_flags(<target>)
include(SasseStage)        # sasse_stage_includes(<target> <name>)
if(SKBUILD)
  sasse_stage_includes(Eigen3::Eigen eigen)   # stable -I paths for incremental wheel builds
endif()

add_subdirectory(cpp)
