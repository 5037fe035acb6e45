"""Process helpers shared by the tests that kill or interrupt child processes (Linux /proc)."""
from __future__ import annotations

import signal
from pathlib import Path


def children(pid: int) -> list[int]:
    """Pids whose parent is ``pid``."""
    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            kids.append(int(stat.parent.name))
    return kids


def alive(pid: int) -> bool:
    """Whether ``pid`` exists and is neither a zombie nor dead."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


def sigint_as_in_a_terminal() -> None:
    """In the child before exec: SIGINT back to its default action, as for a command typed at a terminal.

    A shell without job control starts a background command (``pytest ... &`` in a script, a CI step run
    with ``&``) with SIGINT ignored, and a child inherits that; Python then installs no KeyboardInterrupt
    handler, so a Ctrl-C test would see the run finish with status 0 whatever the code under test does.
    """
    signal.signal(signal.SIGINT, signal.SIG_DFL)
