# The installed package, used from outside the tree: `cmake --install` into a prefix in the
# build folder, then a consumer project (examples/cpp/) configured against it with find_package,
# built and run; and the installed command and Python package started from that prefix.
set(_prefix ${CMAKE_CURRENT_BINARY_DIR}/prefix)
add_test(NAME package.install COMMAND ${CMAKE_COMMAND} -E env --unset=DESTDIR ${CMAKE_COMMAND} --install ${PROJECT_BINARY_DIR} --prefix ${_prefix})
set_tests_properties(package.install PROPERTIES FIXTURES_SETUP pwmerge_package)
add_test(NAME package.consumer
         COMMAND ${CMAKE_CTEST_COMMAND} --build-and-test ${PROJECT_SOURCE_DIR}/examples/cpp ${CMAKE_CURRENT_BINARY_DIR}/consumer
                 --build-generator ${CMAKE_GENERATOR} --build-options -DCMAKE_PREFIX_PATH=${_prefix} -DCMAKE_BUILD_TYPE=Release
                 --test-command pwmerge_consumer ${CMAKE_CURRENT_BINARY_DIR}/consumer-out)
add_test(NAME package.installed_command COMMAND ${_prefix}/${CMAKE_INSTALL_BINDIR}/pwmerge --version)
set_tests_properties(package.consumer package.installed_command PROPERTIES FIXTURES_REQUIRED pwmerge_package)
set_tests_properties(package.installed_command PROPERTIES PASS_REGULAR_EXPRESSION "^pwmerge ${PROJECT_VERSION} ")
if(PWMERGE_PYTHON)
  add_test(NAME package.installed_python
           COMMAND ${CMAKE_COMMAND} -E env PYTHONPATH=${_prefix}/${PWMERGE_PYTHON_INSTALL_DIR}
                   ${Python3_EXECUTABLE} -c "import pwmerge, sys; assert pwmerge.__file__.startswith(sys.argv[1]), pwmerge.__file__; print(pwmerge.__version__)" ${_prefix})
  set_tests_properties(package.installed_python PROPERTIES FIXTURES_REQUIRED pwmerge_package)
endif()
