# cli: the thin `pwmerge` front end over libmerge.
add_executable(pwmerge main.cpp common.cpp merge_io.cpp cmd_synth.cpp cmd_static.cpp cmd_inspect.cpp cmd_verify.cpp cmd_route.cpp
  cmd_calib.cpp cmd_methods.cpp cmd_run.cpp eval_hook.cpp report.cpp report_html.cpp cmd_report.cpp)
target_link_libraries(pwmerge PRIVATE pwmerge::merge pwmerge::recipe CLI11::CLI11 pwmerge_flags)
# serve (router_args.cpp is shared with route).
target_sources(pwmerge PRIVATE router_args.cpp cmd_serve.cpp)
target_link_libraries(pwmerge PRIVATE pwmerge::serve)
