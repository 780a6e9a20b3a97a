// pwmerge/cancel.h — cooperative cancellation of long operations (SIGINT / SIGTERM).
//
// Contract
//  * request_cancel() is async-signal-safe (one lock-free atomic store): a signal handler calls
//    it, and every long loop of the library (modules, tensors, chunks of a copy or a hash,
//    episodes, calibration chunks, pool tasks) calls throw_if_cancelled() often enough that a
//    run stops within a second or two, whatever it is doing.
//  * throw_if_cancelled() throws Error(kIo) "interrupted; nothing was written": staged outputs
//    are removed by their destructors as the exception unwinds.
#pragma once

namespace pwmerge {

void request_cancel() noexcept;
bool cancel_requested() noexcept;
void throw_if_cancelled();
// Forgets an earlier request: for a process that goes on after an interrupted operation (the
// Python module: the next call starts afresh).
void clear_cancel_request() noexcept;

}  // namespace pwmerge
