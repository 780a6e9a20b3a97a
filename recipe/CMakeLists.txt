# recipe: YAML recipes and the grid of merge units they expand to. The one target that needs yaml-cpp.
add_library(pwmerge_recipe src/recipe.cpp)
add_library(pwmerge::recipe ALIAS pwmerge_recipe)
set_target_properties(pwmerge_recipe PROPERTIES EXPORT_NAME recipe)
target_include_directories(pwmerge_recipe PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include> $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_link_libraries(pwmerge_recipe PUBLIC pwmerge::merge PRIVATE $<BUILD_INTERFACE:pwmerge_flags> yaml-cpp)
target_compile_features(pwmerge_recipe PUBLIC cxx_std_20)
