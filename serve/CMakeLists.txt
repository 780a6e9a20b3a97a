# serve: the LCM routing service behind `pwmerge serve` (message conversion, URL rules, I/O).
add_library(pwmerge_serve src/lcm_url.cpp src/lcm_log.cpp src/routing_messages.cpp src/routing_service.cpp)
add_library(pwmerge::serve ALIAS pwmerge_serve)
target_include_directories(pwmerge_serve PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(pwmerge_serve PUBLIC pwmerge::merge pwmerge::lcm_types LCM::lcm PRIVATE pwmerge_flags)
add_dependencies(pwmerge_serve pwmerge_lcm_types)
