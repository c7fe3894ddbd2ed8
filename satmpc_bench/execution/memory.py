"""The peak memory of a process tree (Linux /proc), polled in a thread: what `bench`
reports beside each setup's wall, and what `make bench-memory` measures."""

from __future__ import annotations

import os
import threading


def _pss_bytes(pid: int) -> int:
    # Proportional set size: shared library pages split among the processes using them,
    # so a tree of processes that all import casadi is not counted several times over.
    try:
        with open(f"/proc/{pid}/smaps_rollup") as fh:
            for line in fh:
                if line.startswith("Pss:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def _tree_pids(root: int) -> list[int]:
    """A process and all its descendants (Linux /proc; just ``root`` elsewhere)."""
    children: dict[int, list[int]] = {}
    try:
        entries = os.listdir("/proc")
    except OSError:
        return [root]
    for entry in entries:
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as fh:
                ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(ppid, []).append(int(entry))
    pids, stack = [], [root]
    while stack:
        pid = stack.pop()
        pids.append(pid)
        stack.extend(children.get(pid, []))
    return pids


class PeakMemory:
    """Polls the memory (PSS) of this process tree in a thread; ``peak`` in bytes."""

    def __init__(self, interval: float = 0.25, root: int | None = None) -> None:
        self.peak = 0
        self.root = os.getpid() if root is None else root
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, args=(interval,), daemon=True)

    #: The process tree is listed again every this many polls: listing it reads every
    #: process's /proc entry, while the workers of a run rarely change, and each poll
    #: reads each process's PSS in the kernel: the poller is measurement overhead, kept
    #: to about 1 % of a short run's wall this way.
    TREE_EVERY = 4

    def _poll(self, interval: float) -> None:
        polls = 0
        pids: list[int] = []
        while not self._stop.is_set():
            if polls % self.TREE_EVERY == 0:
                pids = _tree_pids(self.root)
            self.peak = max(self.peak, sum(_pss_bytes(pid) for pid in pids))
            polls += 1
            self._stop.wait(interval)

    def __enter__(self) -> PeakMemory:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
