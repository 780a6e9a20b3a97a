# FindSuiteSparse — Debian 12 ships SuiteSparse 5.12 without CMake config or pkg-config files.
#
# Newer SuiteSparse (>= 7) provides per-component configs; those are tried first. Otherwise the
# headers (in /usr/include/suitesparse on Debian) and libraries are located by hand and wrapped
# in INTERFACE IMPORTED targets:
#   SuiteSparse::CHOLMOD   cholmod + amd camd colamd ccolamd suitesparseconfig + LAPACK/BLAS
#   SuiteSparse::CXSparse  cxsparse
# Result variables: SuiteSparse_FOUND, SuiteSparse_INCLUDE_DIR.

include(FindPackageHandleStandardArgs)

find_package(CHOLMOD CONFIG QUIET)
if(TARGET SuiteSparse::CHOLMOD AND NOT TARGET SuiteSparse::CXSparse)
  find_package(CXSparse CONFIG QUIET)
endif()

if(NOT TARGET SuiteSparse::CHOLMOD)
  find_path(SuiteSparse_INCLUDE_DIR cholmod.h PATH_SUFFIXES suitesparse)
  set(_pwm_ss_components cholmod amd camd colamd ccolamd suitesparseconfig cxsparse)
  set(_pwm_ss_required SuiteSparse_INCLUDE_DIR)
  foreach(_c IN LISTS _pwm_ss_components)
    string(TOUPPER ${_c} _C)
    find_library(SuiteSparse_${_C}_LIBRARY NAMES ${_c})
    list(APPEND _pwm_ss_required SuiteSparse_${_C}_LIBRARY)
  endforeach()
  find_package(LAPACK QUIET)
  find_package_handle_standard_args(SuiteSparse REQUIRED_VARS ${_pwm_ss_required})
  if(SuiteSparse_FOUND)
    add_library(SuiteSparse::CHOLMOD INTERFACE IMPORTED)
    target_include_directories(SuiteSparse::CHOLMOD INTERFACE ${SuiteSparse_INCLUDE_DIR})
    target_link_libraries(SuiteSparse::CHOLMOD INTERFACE
      ${SuiteSparse_CHOLMOD_LIBRARY} ${SuiteSparse_AMD_LIBRARY} ${SuiteSparse_CAMD_LIBRARY}
      ${SuiteSparse_COLAMD_LIBRARY} ${SuiteSparse_CCOLAMD_LIBRARY}
      ${SuiteSparse_SUITESPARSECONFIG_LIBRARY})
    if(LAPACK_FOUND)
      target_link_libraries(SuiteSparse::CHOLMOD INTERFACE ${LAPACK_LIBRARIES})
    endif()
    add_library(SuiteSparse::CXSparse INTERFACE IMPORTED)
    target_include_directories(SuiteSparse::CXSparse INTERFACE ${SuiteSparse_INCLUDE_DIR})
    target_link_libraries(SuiteSparse::CXSparse INTERFACE ${SuiteSparse_CXSPARSE_LIBRARY})
  endif()
else()
  set(SuiteSparse_FOUND TRUE)
endif()
mark_as_advanced(SuiteSparse_INCLUDE_DIR)
