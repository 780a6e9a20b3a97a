# pwmerge_warnings: an INTERFACE target carrying the warning flags for pwmerge's own targets only
# (never global flags, so dependencies and generated code are not affected).
add_library(pwmerge_warnings INTERFACE)
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(pwmerge_warnings INTERFACE
    -Wall -Wextra -Wpedantic -Wshadow -Wnon-virtual-dtor -Wcast-align -Woverloaded-virtual
    -Wimplicit-fallthrough)
  # GCC 12 reports false -Wrestrict positives inside libstdc++'s string concatenation (GCC bug 105329).
  if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU" AND CMAKE_CXX_COMPILER_VERSION VERSION_LESS 13)
    target_compile_options(pwmerge_warnings INTERFACE -Wno-restrict)
  endif()
  if(PWMERGE_WERROR)
    target_compile_options(pwmerge_warnings INTERFACE -Werror)
  endif()
endif()
