# Locate Eigen 3.3+.  Order: a system/user Eigen that CMake finds by itself, then the
# headers of the PyPI package cmeel-eigen.  Inside pip's isolated build CMake does
# not see cmeel-eigen, so we ask the build's own interpreter for its prefix with
# `python -m cmeel cmake` and retry.
find_package(Eigen3 3.3 CONFIG QUIET)
if(NOT TARGET Eigen3::Eigen)
  set(_sasse_py "")
  if(DEFINED Python_EXECUTABLE)
    set(_sasse_py "${Python_EXECUTABLE}")
  elseif(DEFINED Python3_EXECUTABLE)
    set(_sasse_py "${Python3_EXECUTABLE}")
  else()
    find_package(Python3 COMPONENTS Interpreter QUIET)
    if(Python3_FOUND)
      set(_sasse_py "${Python3_EXECUTABLE}")
    endif()
  endif()
  if(_sasse_py)
    execute_process(
      COMMAND "${_sasse_py}" -m cmeel cmake
      OUTPUT_VARIABLE _sasse_cmeel_prefix
      ERROR_QUIET
      RESULT_VARIABLE _sasse_cmeel_rc
      OUTPUT_STRIP_TRAILING_WHITESPACE)
    if(_sasse_cmeel_rc EQUAL 0 AND EXISTS "${_sasse_cmeel_prefix}")
      list(APPEND CMAKE_PREFIX_PATH "${_sasse_cmeel_prefix}")
      find_package(Eigen3 3.3 CONFIG QUIET)
    endif()
  endif()
endif()
if(NOT TARGET Eigen3::Eigen)
  message(FATAL_ERROR
    "sasse needs Eigen >= 3.3. Install a system Eigen (e.g. apt install libeigen3-dev) "
    "or `pip install cmeel-eigen`, or pass -DEigen3_DIR=<dir with Eigen3Config.cmake>.")
endif()
message(STATUS "sasse: Eigen ${Eigen3_VERSION} from ${Eigen3_DIR}")
