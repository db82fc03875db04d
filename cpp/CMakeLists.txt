include(GNUInstallDirs)
if(SKBUILD)
  # In a wheel the C++ package lives inside the Python package, so that
  # `python -m sasse --cmake-dir` can point find_package(sasse) at it.
  set(CMAKE_INSTALL_LIBDIR sasse/lib)
  set(CMAKE_INSTALL_INCLUDEDIR sasse/include)
  set(CMAKE_INSTALL_BINDIR sasse/bin)
endif()
include(CMakePackageConfigHelpers)

configure_file(include/sasse/version.hpp.in
               ${CMAKE_CURRENT_BINARY_DIR}/generated/sasse/version.hpp @ONLY)

# Public headers: the only ones installed.
set(SASSE_PUBLIC_HEADERS
  include/sasse/sasse.hpp
  include/sasse/codec.hpp
  include/sasse/decode.hpp
  include/sasse/encoding.hpp
  include/sasse/format.hpp
  include/sasse/model.hpp
  include/sasse/vlad.hpp
  include/sasse/pgo.hpp
  include/sasse/absolute_pose.hpp
  include/sasse/pose.hpp
  include/sasse/p3p.hpp
  include/sasse/ransac.hpp
  include/sasse/landmarks.hpp
  include/sasse/camera.hpp
  include/sasse/sections.hpp
  include/sasse/local_features.hpp
  include/sasse/localizer.hpp
  include/sasse/tracker.hpp
)
set(SASSE_GENERATED_HEADERS ${CMAKE_CURRENT_BINARY_DIR}/generated/sasse/version.hpp)

add_library(sasse
  src/codec.cpp
  src/decode.cpp
  src/encoding.cpp
  src/crc32.cpp
  src/json.cpp
  src/file_io.cpp
  src/container.cpp
  src/sections.cpp
  src/local_features.cpp
  src/kernels.cpp
  src/thread_pool.cpp
  src/model.cpp
  src/vlad.cpp
  src/pgo.cpp
  src/absolute_pose.cpp
  src/pose.cpp
  src/p3p.cpp
  src/pose_refinement.cpp
  src/landmarks.cpp
  src/binary_landmarks.cpp
  src/camera.cpp
  src/localizer.cpp
  src/tracker.cpp)
add_library(sasse::sasse ALIAS sasse)
set_target_properties(sasse PROPERTIES
  POSITION_INDEPENDENT_CODE ON
  VERSION ${PROJECT_VERSION}
  SOVERSION ${PROJECT_VERSION_MAJOR}
  EXPORT_NAME sasse)
target_compile_features(sasse PUBLIC cxx_std_17)
target_include_directories(sasse
  PUBLIC
    $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
    $<BUILD_INTERFACE:${CMAKE_CURRENT_BINARY_DIR}/generated>
    $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>
  PRIVATE
    ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(sasse PUBLIC Eigen3::Eigen)
sasse_target_flags(sasse)

if(SASSE_AVX2_FLAGS)
  target_sources(sasse PRIVATE src/kernels_avx2.cpp src/vlad_avx2.cpp)
  set_source_files_properties(src/kernels_avx2.cpp src/vlad_avx2.cpp PROPERTIES COMPILE_OPTIONS "${SASSE_AVX2_FLAGS}")
  target_compile_definitions(sasse PRIVATE SASSE_HAVE_AVX2_KERNELS=1)
endif()

if(SASSE_CLMUL_FLAGS)
  target_sources(sasse PRIVATE src/crc32_clmul.cpp)
  set_source_files_properties(src/crc32_clmul.cpp PROPERTIES COMPILE_OPTIONS "${SASSE_CLMUL_FLAGS}")
  target_compile_definitions(sasse PRIVATE SASSE_HAVE_CLMUL_CRC=1)
endif()

find_package(Threads REQUIRED)
target_link_libraries(sasse PRIVATE Threads::Threads)

# ---- install + export: find_package(sasse CONFIG) / sasse::sasse -------------
set(SASSE_CMAKE_DIR ${CMAKE_INSTALL_LIBDIR}/cmake/sasse)
install(TARGETS sasse EXPORT sasseTargets
  ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR}
  LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR}
  RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
install(FILES ${SASSE_PUBLIC_HEADERS} ${SASSE_GENERATED_HEADERS} DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/sasse)
install(EXPORT sasseTargets NAMESPACE sasse:: DESTINATION ${SASSE_CMAKE_DIR})
configure_package_config_file(cmake/sasseConfig.cmake.in
  ${CMAKE_CURRENT_BINARY_DIR}/sasseConfig.cmake
  INSTALL_DESTINATION ${SASSE_CMAKE_DIR})
write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/sasseConfigVersion.cmake
  VERSION ${PROJECT_VERSION} COMPATIBILITY SameMajorVersion)
install(FILES
  ${CMAKE_CURRENT_BINARY_DIR}/sasseConfig.cmake
  ${CMAKE_CURRENT_BINARY_DIR}/sasseConfigVersion.cmake
  cmake/SasseEigen.cmake
  DESTINATION ${SASSE_CMAKE_DIR})

# ---- Python extension: a consumer of the same target a C++ user gets --------
if(SASSE_BUILD_PYTHON)
  find_package(Python 3.9 REQUIRED COMPONENTS Interpreter Development.Module)
  find_package(pybind11 CONFIG REQUIRED)
  sasse_stage_includes(pybind11::pybind11_headers pybind11)
  pybind11_add_module(_core
    bindings/module.cpp
    bindings/bind_codec.cpp
    bindings/bind_decode.cpp
    bindings/bind_format.cpp
    bindings/bind_model.cpp
    bindings/bind_vlad.cpp
    bindings/bind_pgo.cpp
    bindings/bind_pose.cpp
    bindings/bind_landmarks.cpp
    bindings/bind_camera.cpp
    bindings/bind_localizer.cpp
    bindings/bind_tracker.cpp)
  target_link_libraries(_core PRIVATE sasse::sasse)
  sasse_target_flags(_core)
  install(TARGETS _core LIBRARY DESTINATION sasse)
  # Benchmark yardsticks (bench/ only): its own module, built with the AVX2 kernel flags.
  pybind11_add_module(_bench bindings/bench_floor.cpp)
  target_link_libraries(_bench PRIVATE Eigen3::Eigen)
  sasse_target_flags(_bench)
  if(SASSE_AVX2_FLAGS)
    target_compile_options(_bench PRIVATE ${SASSE_AVX2_FLAGS})
  endif()
  install(TARGETS _bench LIBRARY DESTINATION sasse)
endif()
