# Locate Eigen 3.3+: sasse_find_eigen([HINTS dir...] [PYTHON_HINTS dir...]) defines
# Eigen3::Eigen if it can.
# Order: a system/user Eigen that CMake finds by itself (or in HINTS), then the headers
# of the PyPI package cmeel-eigen, whose prefix the Python interpreter reports with
# `python -m cmeel cmake` (inside pip's isolated build CMake does not see cmeel-eigen).
# Used by the build (CMakeLists.txt) and by the installed sasseConfig.cmake, which
# passes the wheel's own site-packages/cmeel.prefix as a hint.
function(sasse_find_eigen)
  cmake_parse_arguments(_arg "" "" "HINTS;PYTHON_HINTS" ${ARGN})
  find_package(Eigen3 3.3 CONFIG QUIET HINTS ${_arg_HINTS})
  if(TARGET Eigen3::Eigen)
    set(Eigen3_VERSION "${Eigen3_VERSION}" PARENT_SCOPE)
    return()
  endif()
  set(_py "")
  if(DEFINED Python_EXECUTABLE)
    set(_py "${Python_EXECUTABLE}")
  elseif(DEFINED Python3_EXECUTABLE)
    set(_py "${Python3_EXECUTABLE}")
  else()
    find_program(_sasse_python NAMES python3 python HINTS ${_arg_PYTHON_HINTS})
    if(_sasse_python)
      set(_py "${_sasse_python}")
    endif()
  endif()
  if(_py)
    execute_process(
      COMMAND "${_py}" -m cmeel cmake
      OUTPUT_VARIABLE _prefix
      ERROR_QUIET
      RESULT_VARIABLE _rc
      OUTPUT_STRIP_TRAILING_WHITESPACE)
    if(_rc EQUAL 0 AND EXISTS "${_prefix}")
      find_package(Eigen3 3.3 CONFIG QUIET HINTS "${_prefix}")
      set(Eigen3_VERSION "${Eigen3_VERSION}" PARENT_SCOPE)
    endif()
  endif()
endfunction()
