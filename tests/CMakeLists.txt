find_package(GTest REQUIRED CONFIG)
include(GoogleTest)

# Shared helpers: building safetensors files and adapter folders in memory or in temp folders.
add_library(pwmerge_test_util STATIC util/test_util.cpp)
target_include_directories(pwmerge_test_util PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(pwmerge_test_util PUBLIC pwmerge::formats Eigen3::Eigen GTest::gtest pwmerge_flags)
target_compile_definitions(pwmerge_test_util PUBLIC
  PWMERGE_FIXTURES_DIR="${PROJECT_SOURCE_DIR}/../shared/fixtures/real-adapters"
  PWMERGE_FUZZ_CORPUS_DIR="${CMAKE_CURRENT_SOURCE_DIR}/fuzz/corpus")
if(TARGET pwmerge)
  target_compile_definitions(pwmerge_test_util PUBLIC PWMERGE_CLI_PATH="$<TARGET_FILE:pwmerge>")
endif()

# pwmerge_add_test(NAME source...): one gtest binary, each TEST registered with CTest.
function(pwmerge_add_test name)
  add_executable(${name} ${ARGN})
  target_link_libraries(${name} PRIVATE pwmerge_test_util GTest::gtest_main pwmerge_flags)
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 300)
endfunction()

file(GLOB _format_tests CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/formats/*_test.cpp)
file(GLOB _merge_tests CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/merge/*_test.cpp)
file(GLOB _cli_tests CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/cli/*_test.cpp)
if(_format_tests)
  pwmerge_add_test(formats_tests ${_format_tests})
endif()
if(_merge_tests)
  pwmerge_add_test(merge_tests ${_merge_tests} merge/bank_fixture.cpp)
  target_link_libraries(merge_tests PRIVATE pwmerge::merge)
  # Private units (sparse TIES) are tested directly.
  target_include_directories(merge_tests PRIVATE ${PROJECT_SOURCE_DIR}/libmerge/src)
endif()
if(_cli_tests)
  pwmerge_add_test(cli_tests ${_cli_tests} merge/bank_fixture.cpp)
  target_link_libraries(cli_tests PRIVATE pwmerge::merge)
  add_dependencies(cli_tests pwmerge)
endif()

file(GLOB _serve_tests CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/serve/*_test.cpp)
if(_serve_tests AND PWMERGE_SERVE)
  pwmerge_add_test(serve_tests ${_serve_tests} serve/serve_fixture.cpp merge/bank_fixture.cpp)
  target_link_libraries(serve_tests PRIVATE pwmerge::serve)
  add_dependencies(serve_tests pwmerge)
endif()

# The service against LCM's Java implementation (the Java types and examples/java's client).
if(PWMERGE_JAVA)
  pwmerge_add_test(serve_java_tests serve_java/java_interop_test.cpp)
  add_dependencies(serve_java_tests pwmerge pwmerge_lcm_java)
  target_compile_definitions(serve_java_tests PRIVATE PWMERGE_JAVA="${Java_JAVA_EXECUTABLE}" PWMERGE_LCM_JAR="${PWMERGE_LCM_JAR}"
                             PWMERGE_JAVA_CLASSPATH="${PWMERGE_LCM_JAR}:${PWMERGE_LCM_TYPES_JAR}:${PWMERGE_LCM_CLIENT_JAR}")
endif()

add_subdirectory(fuzz)

# The installed package from outside the tree (an instrumented install cannot be linked by an
# uninstrumented consumer, so the sanitizer build leaves this out).
if(NOT PWMERGE_SANITIZE)
  add_subdirectory(package)
endif()

# The Python module (python/): pytest against the CLI beside it, one CTest test per file.
if(PWMERGE_PYTHON)
  execute_process(COMMAND ${Python3_EXECUTABLE} -c "import numpy, pytest" RESULT_VARIABLE _pwm_pytest_missing OUTPUT_QUIET ERROR_QUIET)
  if(_pwm_pytest_missing)
    message(STATUS "pwmerge: numpy or pytest missing for ${Python3_EXECUTABLE} (Debian: python3-numpy python3-pytest): the Python module is built but not tested")
  else()
    file(GLOB _python_tests CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/python/test_*.py)
    foreach(_file IN LISTS _python_tests)
      get_filename_component(_name ${_file} NAME_WE)
      add_test(NAME python.${_name} COMMAND ${Python3_EXECUTABLE} -m pytest -q -p no:cacheprovider ${_file}
               WORKING_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR}/python)
      set_tests_properties(python.${_name} PROPERTIES TIMEOUT 600
                           ENVIRONMENT "PYTHONPATH=${PWMERGE_PYTHON_PATH};PWMERGE_CLI=$<TARGET_FILE:pwmerge>")
    endforeach()
    # The README's Python example, on a bank synthesised for it.
    set(_example_dir ${CMAKE_CURRENT_BINARY_DIR}/python-example)
    add_test(NAME python.example_route
             COMMAND sh -c "rm -rf \"$1\" && mkdir -p \"$1\" && \"$2\" synth --profile gr00t-n1.5-tiny --experts 6 --contexts 8 --out \"$1/rbank\" >/dev/null && \"$3\" \"$4\" \"$1/rbank\""
                     sh ${_example_dir} $<TARGET_FILE:pwmerge> ${Python3_EXECUTABLE} ${PROJECT_SOURCE_DIR}/examples/python_route.py)
    set_tests_properties(python.example_route PROPERTIES ENVIRONMENT "PYTHONPATH=${PWMERGE_PYTHON_PATH}"
                         PASS_REGULAR_EXPRESSION "verify: clean.*episode  7: k=")
  endif()
endif()
