# python/: the module behind `import pwmerge` (pybind11). The package is assembled in
# build/python/pwmerge/ (the compiled _pwmerge beside the Python files), so
# PYTHONPATH=build/python imports it from the build tree; `cmake --install` copies it to
# PWMERGE_PYTHON_INSTALL_DIR.
pybind11_add_module(_pwmerge MODULE NO_EXTRAS src/module.cpp src/convert.cpp src/errors.cpp src/calls.cpp src/kwargs.cpp src/commands.cpp src/routing.cpp)
target_link_libraries(_pwmerge PRIVATE pwmerge_commands pwmerge_flags)
set(_package_dir ${CMAKE_CURRENT_BINARY_DIR}/pwmerge)
set_target_properties(_pwmerge PROPERTIES LIBRARY_OUTPUT_DIRECTORY ${_package_dir})
set(_python_files __init__.py errors.py _pwmerge.pyi py.typed)
foreach(_file IN LISTS _python_files)
  configure_file(pwmerge/${_file} ${_package_dir}/${_file} COPYONLY)
endforeach()

# Default: the interpreter's own site directory when it lies under the install prefix (Debian:
# /usr/local/lib/python3.11/dist-packages), relative so that `--prefix` moves it with the rest.
file(RELATIVE_PATH _site_relative ${CMAKE_INSTALL_PREFIX} ${Python3_SITEARCH})
if(_site_relative MATCHES "^\\.\\.")
  set(_site_relative ${CMAKE_INSTALL_LIBDIR}/python${Python3_VERSION_MAJOR}.${Python3_VERSION_MINOR}/site-packages)
endif()
set(PWMERGE_PYTHON_INSTALL_DIR ${_site_relative} CACHE STRING "Where the pwmerge Python package is installed (relative: under the prefix)")
install(TARGETS _pwmerge LIBRARY DESTINATION ${PWMERGE_PYTHON_INSTALL_DIR}/pwmerge)
list(TRANSFORM _python_files PREPEND ${_package_dir}/)
install(FILES ${_python_files} DESTINATION ${PWMERGE_PYTHON_INSTALL_DIR}/pwmerge)
set(PWMERGE_PYTHON_PATH ${CMAKE_CURRENT_BINARY_DIR} PARENT_SCOPE)
