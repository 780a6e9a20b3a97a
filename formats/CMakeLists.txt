# formats: bytes <-> tensors. Knows nothing about merging.
add_library(pwmerge_formats
  src/error.cpp
  src/dtype.cpp
  src/json.cpp
  src/mapped_file.cpp
  src/output.cpp
  src/safetensors.cpp
  src/safetensors_writer.cpp
  src/checkpoint.cpp
  src/peft.cpp
  src/gr00t_metadata.cpp
  src/context_file.cpp
  src/sha256.cpp
  src/hash_cache.cpp
  src/calibration.cpp
  src/folder.cpp
  src/cancel.cpp
  src/hf_cache.cpp
  src/pattern.cpp
  src/key_patterns.cpp)
add_library(pwmerge::formats ALIAS pwmerge_formats)
set_target_properties(pwmerge_formats PROPERTIES EXPORT_NAME formats)
target_include_directories(pwmerge_formats PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include> $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_link_libraries(pwmerge_formats
  PUBLIC nlohmann_json::nlohmann_json
  PRIVATE $<BUILD_INTERFACE:pwmerge_flags> OpenSSL::Crypto RE2::RE2)
target_compile_features(pwmerge_formats PUBLIC cxx_std_20)
if(PWMERGE_SERVE)
  add_subdirectory(lcm)
endif()
