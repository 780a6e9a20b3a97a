# cli: the thin `pwmerge` front end over libmerge.
add_executable(pwmerge main.cpp common.cpp merge_io.cpp cmd_synth.cpp cmd_static.cpp cmd_inspect.cpp cmd_verify.cpp
               router_args.cpp cmd_serve.cpp)
target_link_libraries(pwmerge PRIVATE pwmerge::merge pwmerge::serve CLI11::CLI11 pwmerge_flags)
