# A project outside pwmerge's tree that uses the installed package, as a C++ runtime would:
# find_package(pwmerge) and link pwmerge::merge. Built and run by tests/package (CTest):
#   cmake -S examples/cpp -B build-example -DCMAKE_PREFIX_PATH=PREFIX && cmake --build build-example
#   build-example/pwmerge_consumer OUT_DIR
cmake_minimum_required(VERSION 3.25)
project(pwmerge_consumer LANGUAGES CXX)
find_package(pwmerge 0.1 REQUIRED CONFIG)
add_executable(pwmerge_consumer main.cpp)
target_link_libraries(pwmerge_consumer PRIVATE pwmerge::merge)
