"""Progress on stderr: a redrawn bar on a terminal, plain lines in logs."""
from __future__ import annotations

import sys

_open = False   # a progress bar is on stderr without its newline yet


def bar(i: int, n: int, label: str) -> None:
    global _open
    if not sys.stderr.isatty():     # no \r-redrawn bar in logs and captured output
        return
    width = 30
    done = int(width * i / max(n, 1))
    sys.stderr.write(f"\r[{'#' * done}{'.' * (width - done)}] {i}/{n} {label[:40]:<40}")
    _open = i < n
    if i == n:
        sys.stderr.write("\n")
    sys.stderr.flush()


def end_line() -> None:
    """End an open bar's line, so that a message printed next starts its own."""
    global _open
    if _open:
        sys.stderr.write("\n")
        _open = False


def state(res: dict) -> str:
    """"ok", "DIFFER" (rendered, but GL and the reference disagree) or "ERROR"."""
    if res["ok"]:
        return "ok"
    return "DIFFER" if res.get("figures") and res["paths"] else "ERROR"


class Progress:
    """An on_result callback: a redrawn bar on a TTY, else (unless ``plain=False``) one
    plain line per scene, both on stderr; plain lines come in the order of the scene
    list (a scene is shown once all before it have finished), so logs are the same from
    run to run."""

    def __init__(self, stream=None, label: str = "glpipe", plain: bool = True):
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.label = label
        self.plain = plain            # False: nothing at all when not on a TTY
        self._ready: dict = {}
        self._shown = 0

    def __call__(self, done: int, total: int, index: int, res: dict) -> None:
        if self.tty:
            bar(done, total, res["scene"])
            return
        if not self.plain:
            return
        self._ready[index] = res
        while self._shown in self._ready:
            r = self._ready.pop(self._shown)
            self._shown += 1
            self.stream.write(f"{self.label}: [{self._shown}/{total}] {r['scene']} {state(r)} "
                              f"({r.get('seconds', 0):.2f} s)\n")
            self.stream.flush()
