"""Processes seen from /proc (Linux), for tests that send real signals."""

from __future__ import annotations

import os
from pathlib import Path


def session_processes(sid: int) -> dict[int, str]:
    """``{pid: command line}`` of every live (not zombie) process of session ``sid``."""
    out = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            fields = Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()
            cmd = Path(f"/proc/{d}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if int(fields[3]) == sid and fields[0] != "Z":
            out[int(d)] = cmd[:120]
    return out
