# Fuzz targets. Each target is always built with a small replay main and registered as a CTest
# test that runs it over its seed corpus (corpus/<target>/), so the corpus - including every
# crash found so far - is a regression suite in the ordinary build. With PWMERGE_FUZZ=ON and
# Clang, real libFuzzer binaries are built as well:
#   cmake -S . -B build-fuzz -DCMAKE_CXX_COMPILER=clang++ -DPWMERGE_FUZZ=ON
#   build-fuzz/tests/fuzz/fuzz_safetensors -max_total_time=60 tests/fuzz/corpus/safetensors
# (pass a scratch folder first to keep new inputs out of the checked-in corpus).
# In the corpus, bad_* inputs reproduce crashes found and fixed; slow_* ones were saved by
# libFuzzer as slow on a loaded machine and run in milliseconds alone, kept because long
# pattern lists are worth replaying.
set(_pwmerge_fuzz_targets safetensors adapter_config)

foreach(_target IN LISTS _pwmerge_fuzz_targets)
  add_executable(fuzz_${_target}_replay fuzz_${_target}.cpp replay_main.cpp)
  target_link_libraries(fuzz_${_target}_replay PRIVATE pwmerge::formats pwmerge_flags)
  add_test(NAME fuzz_${_target}_corpus
           COMMAND fuzz_${_target}_replay ${CMAKE_CURRENT_SOURCE_DIR}/corpus/${_target})
  set_tests_properties(fuzz_${_target}_corpus PROPERTIES TIMEOUT 120)
endforeach()

if(PWMERGE_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
    message(WARNING "PWMERGE_FUZZ needs Clang (libFuzzer); only the corpus replay tests are built")
  else()
    # The formats library again, instrumented for coverage and ASan/UBSan, so the fuzzer sees
    # the code it is meant to explore (the regular pwmerge_formats stays uninstrumented).
    get_target_property(_formats_sources pwmerge_formats SOURCES)
    get_target_property(_formats_dir pwmerge_formats SOURCE_DIR)
    list(TRANSFORM _formats_sources PREPEND "${_formats_dir}/")
    set(_fuzz_flags -fsanitize=address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer -g)
    add_library(pwmerge_formats_fuzz STATIC ${_formats_sources})
    target_include_directories(pwmerge_formats_fuzz PUBLIC ${_formats_dir}/include)
    target_link_libraries(pwmerge_formats_fuzz PUBLIC nlohmann_json::nlohmann_json PRIVATE pwmerge_flags OpenSSL::Crypto RE2::RE2)
    target_compile_options(pwmerge_formats_fuzz PRIVATE -fsanitize=fuzzer-no-link ${_fuzz_flags})
    foreach(_target IN LISTS _pwmerge_fuzz_targets)
      add_executable(fuzz_${_target} fuzz_${_target}.cpp)
      target_link_libraries(fuzz_${_target} PRIVATE pwmerge_formats_fuzz pwmerge_flags)
      target_compile_options(fuzz_${_target} PRIVATE -fsanitize=fuzzer ${_fuzz_flags})
      target_link_options(fuzz_${_target} PRIVATE -fsanitize=fuzzer ${_fuzz_flags})
    endforeach()
  endif()
endif()
