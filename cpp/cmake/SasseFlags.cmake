# All per-target compile flags live here; global CMAKE_CXX_FLAGS are never touched.
include(CheckCXXCompilerFlag)

function(sasse_target_flags target)
  if(MSVC)
    target_compile_options(${target} PRIVATE /W4 /permissive-)
  else()
    target_compile_options(${target} PRIVATE -Wall -Wextra -Wpedantic
      $<$<CONFIG:Release>:-O3>)
    if(SASSE_NATIVE)
      target_compile_options(${target} PRIVATE -march=native)
    endif()
  endif()
endfunction()

# Flags for the one translation unit that holds the AVX2/FMA/F16C kernels.  It is
# compiled with these flags and called only after a CPUID check at run time.
set(SASSE_AVX2_FLAGS "")
if(SASSE_SIMD_DISPATCH AND NOT MSVC
   AND CMAKE_SYSTEM_PROCESSOR MATCHES "^(x86_64|AMD64|amd64|i[3-6]86)$")
  check_cxx_compiler_flag("-mavx2 -mfma -mf16c" SASSE_HAVE_AVX2_FLAGS)
  if(SASSE_HAVE_AVX2_FLAGS)
    set(SASSE_AVX2_FLAGS -mavx2 -mfma -mf16c)
  endif()
endif()

# Flags of the carry-less multiplication CRC-32 (crc32_clmul.cpp), also chosen at run
# time by CPUID (PCLMULQDQ, SSE4.1).
set(SASSE_CLMUL_FLAGS "")
if(SASSE_SIMD_DISPATCH AND NOT MSVC
   AND CMAKE_SYSTEM_PROCESSOR MATCHES "^(x86_64|AMD64|amd64|i[3-6]86)$")
  check_cxx_compiler_flag("-msse4.1 -mpclmul" SASSE_HAVE_CLMUL_FLAGS)
  if(SASSE_HAVE_CLMUL_FLAGS)
    set(SASSE_CLMUL_FLAGS -msse4.1 -mpclmul)
  endif()
endif()
