"""Ctrl-C during a long call: KeyboardInterrupt once the library has unwound, nothing left at the
destination or beside it; other Python threads run while a call holds no GIL."""
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time

import pwmerge

SCRIPT = textwrap.dedent("""
    import os, signal, sys, threading, time
    import pwmerge
    bank, out = sys.argv[1], sys.argv[2]
    parent = os.path.dirname(out)
    def interrupt_once_staged():
        # The compile stages its output in a hidden sibling of the destination: interrupt then.
        while not any(n.startswith(".") for n in os.listdir(parent)):
            time.sleep(0.001)
        os.kill(os.getpid(), signal.SIGINT)
    threading.Thread(target=interrupt_once_staged, daemon=True).start()
    try:
        pwmerge.static("ties", bank + "/experts", out, base=bank + "/base", threads=1, space="weight",
                       dtype="f32", **{"lambda": "0.02:1:0.02"})
    except KeyboardInterrupt:
        print("interrupted")
    else:
        print("finished")
""")


def test_ctrl_c_stops_a_compile_and_leaves_nothing(bank, tmp_path):
    out = tmp_path / "merged"
    done = subprocess.run([sys.executable, "-c", SCRIPT, str(bank), str(out)], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "interrupted"
    assert os.listdir(tmp_path) == []


def test_other_threads_run_during_a_call(bank, tmp_path):
    ticks = []
    stop = threading.Event()

    def ticker():
        while not stop.is_set():
            ticks.append(time.monotonic())
            time.sleep(0.001)

    thread = threading.Thread(target=ticker)
    start = time.monotonic()
    thread.start()
    pwmerge.static("tsv", str(bank / "experts"), str(tmp_path / "out"), base=str(bank / "base"), space="weight", threads=1)
    end = time.monotonic()
    stop.set()
    thread.join()
    during = [t for t in ticks if start < t < end]
    # With the GIL held for the whole call the ticker could not run at all in between.
    assert len(during) >= 10, (len(during), end - start)
