# cli: the subcommands (commands.h: options in, the --json report out) as the library
# pwmerge_commands, which the Python module links too; and the thin `pwmerge` front end over it.
add_library(pwmerge_commands STATIC common.cpp merge_io.cpp router_args.cpp cmd_synth.cpp cmd_static.cpp cmd_inspect.cpp
  cmd_verify.cpp cmd_route.cpp cmd_calib.cpp cmd_methods.cpp cmd_run.cpp eval_hook.cpp report.cpp report_html.cpp cmd_report.cpp)
target_include_directories(pwmerge_commands PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(pwmerge_commands PUBLIC pwmerge::merge pwmerge::recipe CLI11::CLI11 PRIVATE pwmerge_flags)
if(PWMERGE_SERVE)
  target_sources(pwmerge_commands PRIVATE cmd_serve.cpp)
  target_link_libraries(pwmerge_commands PUBLIC pwmerge::serve)
  target_compile_definitions(pwmerge_commands PUBLIC PWMERGE_WITH_SERVE)
endif()

add_executable(pwmerge main.cpp)
target_link_libraries(pwmerge PRIVATE pwmerge_commands pwmerge_flags)
install(TARGETS pwmerge RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
