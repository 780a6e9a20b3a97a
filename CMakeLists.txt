cmake_minimum_required(VERSION 3.25)
project(pwmerge VERSION 0.1.0 LANGUAGES CXX
        DESCRIPTION "Model-merging toolkit and checkpoint compiler for LoRA expert banks")

set(PWMERGE_MASTER_PROJECT OFF)
if(CMAKE_SOURCE_DIR STREQUAL PROJECT_SOURCE_DIR)
  set(PWMERGE_MASTER_PROJECT ON)
endif()

option(PWMERGE_TESTS "pwmerge: build the test suite" ${PWMERGE_MASTER_PROJECT})
option(PWMERGE_BENCH "pwmerge: build the benchmarks" ${PWMERGE_MASTER_PROJECT})
option(PWMERGE_FUZZ "pwmerge: build libFuzzer targets (needs clang)" OFF)
option(PWMERGE_WERROR "pwmerge: treat warnings as errors" OFF)
option(PWMERGE_SANITIZE "pwmerge: build with AddressSanitizer and UndefinedBehaviorSanitizer (the test command's second build)" OFF)
option(PWMERGE_NATIVE "pwmerge: optimise for this CPU (-march=native); outputs may then differ in the last bit between machines" OFF)
option(PWMERGE_SERVE "pwmerge: build the LCM routing service (pwmerge serve, pwmerge::serve); needs LCM" ON)
option(PWMERGE_JAVA "pwmerge: build the Java LCM types and client (needs LCM, a JDK and LCM's lcm.jar)" ON)
option(PWMERGE_PYTHON "pwmerge: build the Python module (import pwmerge); needs pybind11 and the Python headers" ON)

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()
set(CMAKE_CXX_EXTENSIONS OFF)
include(GNUInstallDirs)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
list(APPEND CMAKE_MODULE_PATH ${PROJECT_SOURCE_DIR}/cmake)

find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(nlohmann_json 3.11 REQUIRED CONFIG)
find_package(CLI11 REQUIRED CONFIG)
find_package(OpenSSL REQUIRED COMPONENTS Crypto)
find_package(Threads REQUIRED)
find_package(SuiteSparse REQUIRED)
# OpenBLAS picks its GEMM kernels for the CPU at run time, so a generic build still folds
# updates at the speed of the machine (Eigen's own kernels are fixed at compile time).
find_package(OpenBLAS CONFIG REQUIRED)
if(NOT TARGET PWMERGE::OpenBLAS)
  add_library(PWMERGE::OpenBLAS INTERFACE IMPORTED)
  target_include_directories(PWMERGE::OpenBLAS INTERFACE ${OpenBLAS_INCLUDE_DIRS})
  target_link_libraries(PWMERGE::OpenBLAS INTERFACE ${OpenBLAS_LIBRARIES})
endif()
find_package(RE2 REQUIRED)
find_package(yaml-cpp 0.7 REQUIRED CONFIG)
# The parts only some users need are optional: each is built when its dependencies are found.
if(PWMERGE_SERVE)
  find_package(LCM)
  if(NOT LCM_FOUND)
    message(STATUS "pwmerge: LCM not found (Debian: liblcm-dev liblcm-bin): building without `pwmerge serve` and pwmerge::serve")
    set(PWMERGE_SERVE OFF)
  endif()
endif()
if(PWMERGE_JAVA AND PWMERGE_SERVE)
  find_package(Java 11 COMPONENTS Runtime Development)
  find_file(PWMERGE_LCM_JAR lcm.jar PATHS /usr/share/java NO_DEFAULT_PATH)
  if(NOT Java_FOUND OR NOT PWMERGE_LCM_JAR)
    message(STATUS "pwmerge: a JDK or LCM's lcm.jar not found (Debian: default-jdk-headless liblcm-java): building without the Java LCM types")
    set(PWMERGE_JAVA OFF)
  endif()
  set(PWMERGE_LCM_TYPES_JAR ${PROJECT_BINARY_DIR}/java/pwmerge_lcm.jar)
  set(PWMERGE_LCM_CLIENT_JAR ${PROJECT_BINARY_DIR}/java/pwmerge_lcm_client.jar)
else()
  set(PWMERGE_JAVA OFF)
endif()
if(PWMERGE_PYTHON AND PWMERGE_SANITIZE)
  # An instrumented module cannot be loaded into an uninstrumented interpreter.
  message(STATUS "pwmerge: the Python module is not built with PWMERGE_SANITIZE")
  set(PWMERGE_PYTHON OFF)
endif()
if(PWMERGE_PYTHON)
  find_package(Python3 3.9 COMPONENTS Interpreter Development.Module)
  if(Python3_FOUND)
    find_package(pybind11 2.6 CONFIG)
  endif()
  if(NOT Python3_FOUND OR NOT pybind11_FOUND)
    message(STATUS "pwmerge: pybind11 or the Python headers not found (Debian: pybind11-dev python3-dev): building without the Python module")
    set(PWMERGE_PYTHON OFF)
  else()
    # pwmerge's static libraries are linked into the module, a shared object.
    set(CMAKE_POSITION_INDEPENDENT_CODE ON)
    # GCC assumes under -fPIC that any exported function may be interposed at load time, so it
    # stops inlining them into their callers in the same file: bf16 encoding became a call per
    # element (measured 1.32 ns per element, 0.39 ns inlined). Nothing interposes pwmerge's
    # functions; Clang already works this way.
    if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
      add_compile_options(-fno-semantic-interposition)
    endif()
  endif()
endif()

include(PwmergeWarnings)

if(PWMERGE_SANITIZE)
  # Every target of the build, so that no frame of pwmerge runs uninstrumented. The vptr check
  # is off: liblcm's C++ header hands each subscription through its C dispatch as void* and
  # UBSan reports the cast back in lcm-cpp-impl.hpp (LCMMHUntypedSubscription::cb_func) as an
  # invalid vptr, with ASan seeing no bad access there; not a pwmerge frame, and not fixable here.
  add_compile_options(-fsanitize=address,undefined -fno-sanitize=vptr -fno-sanitize-recover=undefined -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address,undefined -fno-sanitize=vptr)
  # Not position-independent: the instrumented binaries carry 1.6 million relative relocations
  # (each sanitizer check site's data points at its source location and types); applying them
  # took 0.15 s of each process start (`pwmerge --version`: 0.36 s -> 0.21 s), and the test
  # suite starts many such processes.
  add_link_options($<$<STREQUAL:$<TARGET_PROPERTY:TYPE>,EXECUTABLE>:-no-pie>)
endif()

# Flags shared by pwmerge's own targets.
add_library(pwmerge_flags INTERFACE)
target_compile_features(pwmerge_flags INTERFACE cxx_std_20)
target_compile_definitions(pwmerge_flags INTERFACE $<$<CONFIG:Debug>:_GLIBCXX_ASSERTIONS>)
# Eigen's MPL2-only subset keeps its LGPL parts out of the build.
target_compile_definitions(pwmerge_flags INTERFACE EIGEN_MPL2_ONLY)
if(PWMERGE_NATIVE)
  target_compile_options(pwmerge_flags INTERFACE -march=native)
endif()
# Eigen's own dense kernels are fixed at compile time (SSE2 in a generic build); with
# EIGEN_USE_BLAS its large double products go to OpenBLAS, which picks AVX2/AVX-512 kernels at
# run time. Defined for every pwmerge target so all of them see one Eigen configuration.
target_compile_definitions(pwmerge_flags INTERFACE EIGEN_USE_BLAS)
target_link_libraries(pwmerge_flags INTERFACE pwmerge_warnings PWMERGE::OpenBLAS)

add_subdirectory(formats)
add_subdirectory(libmerge)
add_subdirectory(recipe)
if(PWMERGE_SERVE)
  add_subdirectory(serve)
endif()
add_subdirectory(cli)
if(PWMERGE_PYTHON)
  add_subdirectory(python)
endif()
include(PwmergeInstall)

if(PWMERGE_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
if(PWMERGE_BENCH)
  add_subdirectory(bench)
endif()
