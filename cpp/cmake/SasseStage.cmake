# Persistent wheel builds (scikit-build-core `build-dir`): pip builds in an isolated
# environment whose path is new every time (/tmp/pip-build-env-XXXX), and Eigen
# (cmeel-eigen) and pybind11 headers come from it.  Compiling with -I<that path> would
# change every compile command and rebuild the whole core on the next `pip install`.
# sasse_stage_includes copies the headers of an imported target into the build
# directory, rewriting only files whose content changed, and points the target there,
# so the commands and the header timestamps stay the same between installs.
function(sasse_stage_includes target name)
  if(NOT TARGET ${target} OR CMAKE_VERSION VERSION_LESS 3.21)
    return()
  endif()
  get_target_property(_dirs ${target} INTERFACE_INCLUDE_DIRECTORIES)
  if(NOT _dirs)
    return()
  endif()
  set(_staged "")
  set(_i 0)
  foreach(_dir IN LISTS _dirs)
    if(NOT IS_DIRECTORY "${_dir}")
      list(APPEND _staged "${_dir}")
      continue()
    endif()
    set(_dst "${CMAKE_BINARY_DIR}/_staged/${name}/${_i}")
    file(GLOB_RECURSE _files RELATIVE "${_dir}" "${_dir}/*")
    foreach(_f IN LISTS _files)
      get_filename_component(_sub "${_dst}/${_f}" DIRECTORY)
      file(MAKE_DIRECTORY "${_sub}")
      file(COPY_FILE "${_dir}/${_f}" "${_dst}/${_f}" ONLY_IF_DIFFERENT)
    endforeach()
    list(APPEND _staged "${_dst}")
    math(EXPR _i "${_i} + 1")
  endforeach()
  set_target_properties(${target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_staged}")
endfunction()
