# bench/: micro-benchmarks of the merge kernels (Google Benchmark) and an end-to-end script
# (run_e2e.sh). Benchmarks are not tests: nothing here is registered with CTest.
# Files with very many tensors for header_scale.sh (needs no benchmark library).
add_executable(pwmerge_wide_header wide_header.cpp)
target_link_libraries(pwmerge_wide_header PRIVATE pwmerge::formats pwmerge_flags)

find_package(benchmark CONFIG)
if(NOT benchmark_FOUND)
  message(STATUS "pwmerge: Google Benchmark not found (Debian: libbenchmark-dev); skipping pwmerge_bench")
  return()
endif()

if(PWMERGE_SERVE)  # it also times the service's message conversion
  add_executable(pwmerge_bench micro_bench.cpp)
  target_link_libraries(pwmerge_bench PRIVATE pwmerge::merge pwmerge::serve benchmark::benchmark pwmerge_flags)
endif()

add_executable(pwmerge_route_bench route_bench.cpp)
target_link_libraries(pwmerge_route_bench PRIVATE pwmerge::merge benchmark::benchmark pwmerge_flags)
