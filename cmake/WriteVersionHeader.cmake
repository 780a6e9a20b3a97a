# Writes pwmerge/version.h with the commit the sources are at when the build runs (not when it
# was configured), so manifests never record a stale commit after a pull and an incremental
# build. configure_file leaves the header untouched while its content is the same, so nothing
# recompiles unless the commit changed.
# Inputs: SOURCE_DIR, INPUT (version.h.in), OUTPUT, PROJECT_VERSION.
execute_process(COMMAND git -C ${SOURCE_DIR} rev-parse --short=12 HEAD
                OUTPUT_VARIABLE PWMERGE_GIT_COMMIT OUTPUT_STRIP_TRAILING_WHITESPACE
                ERROR_QUIET RESULT_VARIABLE git_rc)
if(NOT git_rc EQUAL 0)
  set(PWMERGE_GIT_COMMIT "unknown")
endif()
configure_file(${INPUT} ${OUTPUT} @ONLY)
