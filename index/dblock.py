"""One writer at a time, for a whole command; readers between its writes.

DuckDB admits one process that writes a file and, while it has the file open, no process that
reads it. `placemine index` runs its stages in processes of their own, one after the other,
so DuckDB's own lock leaves the file free between two stages, and a reader (`query`, `stats`)
is refused while a stage has it open. Two lock files beside the database fix both:

- ``<db>.lock`` is the **writer lock**: a writing command takes it (``flock``) before it opens
  the database and holds it to its end, stage processes included (a stage process runs under
  its coordinator's lock: :meth:`WriterLock.inherited`). It holds the holder's command line,
  PID and start, so a second writer is refused with one line naming the command.
- ``<db>.readers`` lets **readers in**: a reader that finds the file busy while a writer holds
  the lock takes a shared ``flock`` on it and retries; the writer, between two results of its
  stage (:func:`index.stage.run_chunked`) and before each stage, sees the reader waiting,
  closes the database and waits until the readers are done. What a reader sees is a
  consistent snapshot: every committed chunk, nothing of the chunk being computed.

Both files go when the writer lock is released; a killed writer's stay, unlocked, and the
next writer takes them over. ``flock`` locks are released by the kernel when their process
dies, however it dies.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import shlex
import sys
import time
from dataclasses import dataclass
from pathlib import Path

POLL_S = 0.02


def lock_path(db: str | os.PathLike) -> Path:
    """The writer lock file of database ``db``: ``<db>.lock``."""
    p = Path(db)
    return p.with_name(p.name + ".lock")


def readers_path(db: str | os.PathLike) -> Path:
    """The readers' file of database ``db``: ``<db>.readers``."""
    p = Path(db)
    return p.with_name(p.name + ".readers")


def runs_placemine(argv: list[str]) -> bool:
    """Whether a command line runs placemine: its ``placemine`` script or ``-m placemine``.

    Not any mention of the word: an interpreter in ``.../placemine/.venv/bin/python`` (a
    checkout named placemine) running something else is another program.
    """
    return _placemine_args(argv) is not None


def _placemine_args(argv: list[str]) -> list[str] | None:
    for i, a in enumerate(argv):
        if os.path.basename(a) == "placemine":
            return argv[i + 1:]
        if a == "-m" and i + 1 < len(argv) and argv[i + 1].split(".")[0] == "placemine":
            return argv[i + 2:]
    return None


def command_line(argv: list[str] | None = None) -> str:
    """This process' command as a user typed it: ``placemine index PHOTOS`` (without the
    ``--db`` the message names anyway), else the program and its arguments."""
    argv = list(getattr(sys, "orig_argv", sys.argv) if argv is None else argv)
    args = _placemine_args(argv)
    if args is None:
        words = [os.path.basename(argv[0]) if argv else "python", *argv[1:]]
        if len(words) > 2 and words[1] == "-c":
            return shlex.join(words[:2]) + " …"  # not the script's text
    else:
        words, skip = ["placemine"], False
        for a in args:
            if skip:
                skip = False
            elif a == "--db":
                skip = True
            elif not a.startswith("--db="):
                words.append(a)
    text = shlex.join(words)
    return text if len(text) <= 100 else text[:99] + "…"


@dataclass(frozen=True)
class Holder:
    """Who holds a writer lock: ``command`` (:func:`command_line`), ``pid``, ``since`` (epoch s)."""

    command: str
    pid: int
    since: float

    def describe(self) -> str:
        """``placemine index PHOTOS (PID 4242, since 12:01)``."""
        t = time.localtime(self.since)
        fmt = "%H:%M" if time.time() - self.since < 20 * 3600 else "%Y-%m-%d %H:%M"
        return f"{self.command} (PID {self.pid}, since {time.strftime(fmt, t)})"


class LockHeld(Exception):  # noqa: N818 - a state, reported as StoreInUseError by the store
    """Another process holds the writer lock."""

    def __init__(self, holder: Holder | None):
        super().__init__(holder.describe() if holder else "another process")
        self.holder = holder


def _read_holder(fd: int) -> Holder | None:
    try:
        data = json.loads(os.pread(fd, 4096, 0) or b"null")
        return Holder(str(data["command"]), int(data["pid"]), float(data["since"]))
    except (OSError, ValueError, KeyError, TypeError):
        return None


def holder(db: str | os.PathLike) -> Holder | None:
    """The process holding ``db``'s writer lock now, or None when no process holds it."""
    try:
        fd = os.open(lock_path(db), os.O_RDONLY | os.O_CLOEXEC)
    except OSError:
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            pass  # held: by whom
        else:
            return None  # a killed writer's file, unlocked
        for _ in range(50):  # the holder writes its line just after it took the lock
            h = _read_holder(fd)
            if h is not None:
                return h
            time.sleep(POLL_S)
        return Holder("another process", 0, time.time())
    finally:
        os.close(fd)


def _open_locked(path: Path, how: int) -> int:
    """Open (creating) ``path`` and ``flock`` it, making sure the lock is on the file that
    is at ``path`` (a releasing holder unlinks it: a lock on the unlinked file is no lock)."""
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, how)
            try:
                same = os.stat(path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
        except BaseException:
            os.close(fd)
            raise
        if same:
            return fd
        os.close(fd)


_HELD: dict[str, list] = {}  # resolved db path -> [WriterLock, stores using it] in this process


class WriterLock:
    """The writer lock of one database, held by this process (or by its parent).

    Use :meth:`acquire` (a writing command) or :meth:`inherited` (a stage process of
    `placemine index`), :meth:`release` when done.
    """

    def __init__(self, db: Path, fd: int | None, readers_fd: int | None, owned: bool):
        self.db, self._fd, self._readers_fd, self.owned = db, fd, readers_fd, owned

    @classmethod
    def acquire(cls, db: str | os.PathLike) -> WriterLock:
        """Take the writer lock of ``db`` (shared by every store of this process).

        Raises
        ------
        LockHeld
            Another process holds it.
        OSError
            The lock file cannot be created (a read-only folder).
        """
        db = Path(db)
        key = str(db.resolve())
        held = _HELD.get(key)
        if held is not None:
            held[1] += 1
            return held[0]
        for _ in range(20):
            try:
                fd = _open_locked(lock_path(db), fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                h = holder(db)
                if h is not None:
                    raise LockHeld(h) from None
                time.sleep(POLL_S)  # it was released meanwhile, or a reader looked at it
        else:
            raise LockHeld(holder(db))
        line = json.dumps({"command": command_line(), "pid": os.getpid(), "since": time.time()}).encode()
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, line + b"\n", 0)
            readers_fd = os.open(readers_path(db), os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError:
            os.close(fd)  # no half-taken lock: the caller goes on without one
            raise
        lock = cls(db, fd, readers_fd, owned=True)
        _HELD[key] = [lock, 1]
        return lock

    @classmethod
    def inherited(cls, db: str | os.PathLike) -> WriterLock:
        """The lock this process' parent holds for it (a stage process of `placemine index`,
        which dies with its parent: :func:`index.processes.die_with_parent`).

        Raises
        ------
        LockHeld
            The parent does not hold it (another process does, or none).
        """
        db = Path(db)
        h = holder(db)
        if h is None and not lock_path(db).exists():
            return cls(db, None, None, owned=False)  # the parent could not make lock files either
        if h is None or h.pid != os.getppid():
            raise LockHeld(h)
        try:
            readers_fd = os.open(readers_path(db), os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError:
            readers_fd = None
        return cls(db, None, readers_fd, owned=False)

    def release(self) -> None:
        """Give the lock up (the last store of this process that uses it): its files go."""
        key = str(self.db.resolve())
        held = _HELD.get(key)
        if held is not None and held[0] is self:
            held[1] -= 1
            if held[1] > 0:
                return
            del _HELD[key]
        if self.owned and self._fd is not None:
            # unlinked while locked: a process that opened them meanwhile sees another inode
            for p in (readers_path(self.db), lock_path(self.db)):
                with contextlib.suppress(OSError):
                    os.unlink(p)
        for fd in (self._readers_fd, self._fd):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._fd = self._readers_fd = None

    def readers_waiting(self) -> bool:
        """Whether a reader waits for the database (or reads it): cheap, one ``flock``."""
        if self._readers_fd is None:
            return False
        try:
            fcntl.flock(self._readers_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(self._readers_fd, fcntl.LOCK_UN)
        return False

    def wait_for_readers(self, timeout_s: float) -> bool:
        """Wait (the database closed) until no reader waits or reads; False after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while self.readers_waiting():
            if time.monotonic() > deadline:
                return False
            time.sleep(POLL_S)
        return True


class ReaderTicket:
    """A reader's shared lock on ``<db>.readers``: "let me in" to the writer, held until the
    reader closes the database."""

    def __init__(self, fd: int):
        self._fd = fd

    @classmethod
    def take(cls, db: str | os.PathLike) -> ReaderTicket | None:
        """Announce a reader; None when no writer made the readers' file (none is running)."""
        try:
            fd = os.open(readers_path(db), os.O_RDWR | os.O_CLOEXEC)
        except OSError:
            return None
        fcntl.flock(fd, fcntl.LOCK_SH)  # shared: never waits on other readers, nor on writers
        return cls(fd)

    def release(self) -> None:
        if self._fd is not None:
            with contextlib.suppress(OSError):
                os.close(self._fd)
            self._fd = None
