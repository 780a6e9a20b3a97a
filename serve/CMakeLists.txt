# serve: the LCM routing service behind `pwmerge serve` (message conversion, URL rules, I/O).
add_library(pwmerge_serve src/lcm_url.cpp src/lcm_log.cpp src/routing_messages.cpp src/routing_service.cpp)
add_library(pwmerge::serve ALIAS pwmerge_serve)
set_target_properties(pwmerge_serve PROPERTIES EXPORT_NAME serve)
target_include_directories(pwmerge_serve PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include> $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_link_libraries(pwmerge_serve PUBLIC pwmerge::merge pwmerge::lcm_types LCM::lcm PRIVATE $<BUILD_INTERFACE:pwmerge_flags>)
add_dependencies(pwmerge_serve pwmerge_lcm_types)
