# `cmake --install`: the pwmerge binary (cli/), the libraries with their public headers, and a
# CMake package (find_package(pwmerge)) exporting pwmerge::formats, pwmerge::merge,
# pwmerge::recipe and, where built, pwmerge::serve (with pwmerge::lcm_types, its messages).
include(CMakePackageConfigHelpers)
set(PWMERGE_INSTALL_CMAKEDIR ${CMAKE_INSTALL_LIBDIR}/cmake/pwmerge CACHE STRING "Where pwmergeConfig.cmake is installed")

set(_pwm_libraries pwmerge_formats pwmerge_merge pwmerge_recipe)
if(PWMERGE_SERVE)
  list(APPEND _pwm_libraries pwmerge_serve pwmerge_lcm_types)
endif()
install(TARGETS ${_pwm_libraries} EXPORT pwmergeTargets
        ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR} LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR})

# Public headers only: each library's include/ tree (the .in template is the build's business).
foreach(_dir formats libmerge recipe)
  install(DIRECTORY ${PROJECT_SOURCE_DIR}/${_dir}/include/ DESTINATION ${CMAKE_INSTALL_INCLUDEDIR} FILES_MATCHING PATTERN "*.h")
endforeach()
install(FILES ${PROJECT_BINARY_DIR}/libmerge/generated/pwmerge/version.h DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/pwmerge)
if(PWMERGE_SERVE)
  install(DIRECTORY ${PROJECT_SOURCE_DIR}/serve/include/ DESTINATION ${CMAKE_INSTALL_INCLUDEDIR} FILES_MATCHING PATTERN "*.h")
  install(DIRECTORY ${PROJECT_BINARY_DIR}/formats/lcm/generated/pwmerge_lcm DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
endif()

install(EXPORT pwmergeTargets NAMESPACE pwmerge:: DESTINATION ${PWMERGE_INSTALL_CMAKEDIR})
configure_package_config_file(${PROJECT_SOURCE_DIR}/cmake/pwmergeConfig.cmake.in ${PROJECT_BINARY_DIR}/pwmergeConfig.cmake
                              INSTALL_DESTINATION ${PWMERGE_INSTALL_CMAKEDIR})
write_basic_package_version_file(${PROJECT_BINARY_DIR}/pwmergeConfigVersion.cmake COMPATIBILITY SameMinorVersion)
# The find modules of the dependencies that ship no CMake package of their own on Debian 12.
install(FILES ${PROJECT_BINARY_DIR}/pwmergeConfig.cmake ${PROJECT_BINARY_DIR}/pwmergeConfigVersion.cmake
              ${PROJECT_SOURCE_DIR}/cmake/FindSuiteSparse.cmake ${PROJECT_SOURCE_DIR}/cmake/FindRE2.cmake
              ${PROJECT_SOURCE_DIR}/cmake/FindLCM.cmake
        DESTINATION ${PWMERGE_INSTALL_CMAKEDIR})
