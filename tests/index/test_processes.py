"""How placemine's processes take stop signals."""

from __future__ import annotations

import subprocess
import sys
import textwrap


def test_an_interrupt_that_lands_in_a_finalizer_is_delivered_again_without_a_traceback():
    """Ctrl-C while a pool shut down landed in a multiprocessing semaphore's finalizer: Python
    printed "Exception ignored in: <Finalize object, dead>" with the handler's traceback and
    dropped the interrupt. Now it is raised again in the main thread, silently."""
    code = textwrap.dedent("""
        import os, signal, time
        from index.processes import Interrupted, interrupt_on_signals

        # as a terminal starts it: a suite run in the background of a script has SIGINT ignored,
        # and an ignored signal stays ignored (nohup semantics)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        interrupt_on_signals()

        class Finalized:
            def __del__(self):  # the signal arrives and is handled while a finalizer runs
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.2)

        try:
            f = Finalized()
            del f
            for _ in range(50):
                time.sleep(0.02)
            print("not interrupted")
        except Interrupted as e:
            print("interrupted", e.exit_code)
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.stdout.strip() == "interrupted 130", (r.stdout, r.stderr)
    assert "Exception ignored" not in r.stderr and "Traceback" not in r.stderr, r.stderr
