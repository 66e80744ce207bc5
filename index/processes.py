"""How placemine's processes end: with their parent, and on Ctrl-C, SIGTERM or SIGHUP alike.

`placemine index` runs each stage in a process of its own, which starts a pool of workers
(through multiprocessing's forkserver). Two rules hold for every process of that tree:

- **It dies with its parent.** A child asks the kernel for SIGKILL when its parent dies
  (Linux ``PR_SET_PDEATHSIG``) and, everywhere, watches its creator's multiprocessing
  sentinel (a pipe end the kernel closes when the creator dies) from a thread; so a
  ``kill -9`` of the coordinator takes the stage process with it, the stage process its
  forkserver and workers, within milliseconds.
- **A stop signal is an interrupt.** SIGTERM and SIGHUP raise :class:`Interrupted` (a
  ``KeyboardInterrupt``) as Ctrl-C does, so what finished is committed, the run is recorded
  ``interrupted`` and the command exits 128 + the signal's number. Workers ignore the three
  signals: the process that started them ends them.

pycolmap installs glog's failure handler when it is imported, which prints a C stack trace
for SIGTERM; :func:`keep_signal_handlers` around the import keeps placemine's handlers.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
from collections.abc import Iterator

# The signals that stop a placemine command as Ctrl-C does (SIGHUP: the terminal closed).
STOP_SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, n))
_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


class Interrupted(KeyboardInterrupt):
    """A stop signal (SIGINT, SIGTERM or SIGHUP) reached a placemine process.

    A ``KeyboardInterrupt``, so every ``except KeyboardInterrupt`` path (commit what finished,
    record the run ``interrupted``, end the workers) runs for all three alike.

    Parameters
    ----------
    signum : int
        The signal received.
    """

    def __init__(self, signum: int = signal.SIGINT):
        super().__init__(int(signum))
        self.signum = int(signum)

    @property
    def exit_code(self) -> int:
        """The shell's code for a process ended by the signal: 128 + its number."""
        return 128 + self.signum


def exit_code(exc: BaseException | None) -> int:
    """128 + the signal that interrupted, for an :class:`Interrupted` anywhere in ``exc``'s
    chain (click wraps it in an ``Abort``); 130 (Ctrl-C) otherwise."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, Interrupted):
            return exc.exit_code
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return 128 + signal.SIGINT


def interrupt_on_signals(signums: tuple[int, ...] = STOP_SIGNALS) -> bool:
    """Make each of ``signums`` raise :class:`Interrupted` in the main thread, once.

    After the first one, further stop signals are ignored: the cleanup the first started
    (committing the finished chunk, recording the run, ending the workers) must not be cut
    short by a second Ctrl-C or by the SIGINT a coordinator forwards to its stage. A signal
    this process was started ignoring stays ignored (``nohup placemine index ...``, a job in
    the background of a script), as Python leaves an ignored SIGINT.

    Returns
    -------
    bool
        False when not called from the main thread (only it may set handlers).
    """
    if threading.current_thread() is not threading.main_thread():
        return False

    fired: list[int] = []

    def handler(signum, _frame):
        # stays installed, a no-op after the first: set to SIG_IGN here, a second signal that
        # arrived before this ran would raise "Signal 2 ignored due to race condition"
        if fired:
            return
        fired.append(signum)
        raise Interrupted(signum)

    for s in signums:
        if signal.getsignal(s) != signal.SIG_IGN:
            signal.signal(s, handler)
    _HANDLED["fired"] = fired
    if sys.unraisablehook is not _redeliver_unraisable:
        _HANDLED["hook"] = sys.unraisablehook
        sys.unraisablehook = _redeliver_unraisable
    return True


# the stop signals' state of the handler last installed (see _redeliver_unraisable), and
# how long after a finalizer swallowed an interrupt it is sent again
REDELIVER_S = 0.05
_HANDLED: dict = {"fired": None, "hook": sys.unraisablehook}


def _redeliver_unraisable(unraisable) -> None:
    """An :class:`Interrupted` raised where Python cannot raise it (a finalizer: Ctrl-C as a
    pool shut down landed in a multiprocessing semaphore's cleanup) is delivered again, to
    the main thread's next line, instead of being printed as "Exception ignored in ..." with
    its traceback and lost (the process went on as if never interrupted)."""
    fired = _HANDLED["fired"]
    exc = unraisable.exc_value
    if isinstance(exc, Interrupted) and fired:
        fired.clear()  # the handler raises once more
        # sent again a moment later, once this hook and the finalizer have returned (sent
        # now, the handler runs at once, inside the hook, and raises where it cannot again)
        t = threading.Timer(REDELIVER_S, os.kill, (os.getpid(), exc.signum))
        t.daemon = True
        t.start()
        return
    _HANDLED["hook"](unraisable)


def ignore_stop_signals() -> None:
    """Ignore SIGINT, SIGTERM and SIGHUP (pool workers: their coordinator ends them; a worker
    that died of the signal first would turn its item into a recorded error)."""
    for s in STOP_SIGNALS:
        with contextlib.suppress(ValueError, OSError):
            signal.signal(s, signal.SIG_IGN)


@contextlib.contextmanager
def stop_signals_ignored() -> Iterator[None]:
    """Ignore the stop signals while a helper process is started (a forkserver, the resource
    tracker): it inherits the ignored dispositions, so a signal sent to the whole process
    group (a closed terminal, ``kill -TERM -PGID``) leaves it to the processes that end it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, signal.SIG_IGN) for s in STOP_SIGNALS}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


@contextlib.contextmanager
def stop_signals_blocked() -> Iterator[None]:
    """Block the stop signals while a child process is started.

    The child inherits the blocked mask across ``exec``: a signal sent to it while it is still
    importing waits until it has set its handlers and unblocked (:func:`unblock_stop_signals`),
    instead of killing it with a traceback or being lost. One that reaches this process inside
    the block is delivered when it ends.
    """
    if not hasattr(signal, "pthread_sigmask"):  # pragma: no cover - not POSIX
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, set(STOP_SIGNALS))
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def start_resource_tracker() -> None:
    """Start multiprocessing's resource tracker (a no-op while it runs) for the processes
    this one starts: with the stop signals blocked (it outlives a SIGHUP sent to the whole
    group) and without its warning about the semaphores of a pool whose coordinator was killed
    (``kill -9``): it still removes them, quietly."""
    from multiprocessing import resource_tracker

    quiet = "ignore::UserWarning:multiprocessing.resource_tracker"
    old = os.environ.get("PYTHONWARNINGS")
    os.environ["PYTHONWARNINGS"] = f"{old},{quiet}" if old else quiet
    try:
        with stop_signals_blocked():
            resource_tracker.ensure_running()
    finally:
        if old is None:
            os.environ.pop("PYTHONWARNINGS", None)
        else:
            os.environ["PYTHONWARNINGS"] = old


def unblock_stop_signals() -> None:
    """Deliver the stop signals again (a child started by :func:`stop_signals_blocked`)."""
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, set(STOP_SIGNALS))


@contextlib.contextmanager
def keep_signal_handlers() -> Iterator[None]:
    """Keep this process' SIGTERM handler across a block that imports pycolmap.

    pycolmap's import installs glog's failure handler for SIGTERM (a 25-line C stack trace,
    then death). The signal is blocked during the block (one arriving then is delivered
    after it, to placemine's handler) and the handler Python had is set again.
    """
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "pthread_sigmask"):
        yield
        return
    keep = signal.SIGTERM
    before = signal.getsignal(keep)
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {keep})
    try:
        yield
    finally:
        signal.signal(keep, before if before is not None else signal.SIG_DFL)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)


def die_with_parent() -> None:
    """End this process as soon as the process that started it dies, however it died.

    Linux: the kernel sends SIGKILL when the parent *thread* that forked this process ends
    (``PR_SET_PDEATHSIG``; placemine starts its processes from main threads). Everywhere:
    a daemon thread waits on multiprocessing's sentinel of the creator and exits (this also
    covers a pool worker, whose parent is the forkserver and whose creator is the stage
    process). A parent already gone before either was armed ends this process at once.
    """
    import multiprocessing
    import multiprocessing.connection

    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):  # pragma: no cover - no prctl
            pass
    parent = multiprocessing.parent_process()
    sentinel = getattr(parent, "sentinel", None) if parent is not None else None
    if sentinel is None:
        return
    if multiprocessing.connection.wait([sentinel], timeout=0):
        os._exit(1)  # the creator died before the watch was set

    def watch() -> None:
        multiprocessing.connection.wait([sentinel])
        os._exit(1)

    threading.Thread(target=watch, name="placemine-die-with-parent", daemon=True).start()
