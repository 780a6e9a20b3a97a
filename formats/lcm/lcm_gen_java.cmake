# cmake -P lcm_gen_java.cmake: lcm-gen --java for pwmerge's message types into OUT_DIR, then one
# fix to its output. LCM 1.3.1's lcm-gen writes copy() of an array sized by an int64 field as
# System.arraycopy(..., this.num_values), a long where Java takes an int, which javac refuses;
# the allocation beside it already casts, so the same cast is added there. The wire format,
# the fingerprints and every encode/decode line are lcm-gen's, unchanged.
execute_process(COMMAND ${LCM_GEN} --java --jpath ${OUT_DIR} ${SOURCES} RESULT_VARIABLE failed)
if(failed)
  message(FATAL_ERROR "lcm-gen --java failed")
endif()
set(_file ${OUT_DIR}/pwmerge_lcm/routing_context_t.java)
file(READ ${_file} _text)
set(_from "outobj.values, 0, this.num_values)")
string(FIND "${_text}" "${_from}" _at)
if(_at LESS 0)
  message(FATAL_ERROR "lcm-gen's routing_context_t.java has changed: review the copy() fix in ${CMAKE_CURRENT_LIST_FILE}")
endif()
string(REPLACE "${_from}" "outobj.values, 0, (int) this.num_values)" _text "${_text}")
file(WRITE ${_file} "${_text}")
