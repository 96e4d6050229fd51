"""The launcher's temporary folder, which even a SIGKILLed launcher does not leave behind, and the
process checks that the launcher and its nodes share. Core library: no rclpy.

A LaunchDir holds an owner file (the launcher's pid and start time). stop() removes it; if the
launcher dies without stop(), a janitor removes it: this module run as a program, whose stdin is a
pipe from the launcher, so end-of-file means the launcher is gone however it died. A launcher
starting up also removes the folders of dead owners (a janitor that was killed too).

    python -m perception_nodes.core.launch_dir FOLDER    # the janitor (started by LaunchDir.guard)
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import weakref
from pathlib import Path

PREFIX = "roadsense-launch-"
OWNER_FILE = "owner"
# Set by the launcher in every node's environment: run_node watches this pid and stops when it is gone.
PARENT_PID_ENV = "ROADSENSE_LAUNCHER_PID"
_STARTTIME_FIELD = 19  # /proc/PID/stat field 22 (starttime), counted after the ")" that ends the name


def _stat_fields(pid: int) -> list[str] | None:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None


def process_start_ticks(pid: int) -> int | None:
    """When the process started (clock ticks since boot), None where /proc does not say."""
    fields = _stat_fields(pid)
    return int(fields[_STARTTIME_FIELD]) if fields else None


def process_alive(pid: int, start_ticks: int | None = None) -> bool:
    """True while `pid` runs (a zombie does not), and, given `start_ticks`, is still that process
    (pids are reused)."""
    if not Path("/proc/self/stat").exists():  # no /proc: existence is all we can tell
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            pass
        return True
    fields = _stat_fields(pid)
    if fields is None or fields[0] in ("Z", "X"):
        return False
    return start_ticks is None or int(fields[_STARTTIME_FIELD]) == start_ticks


def _owner(folder: Path) -> tuple[int, int | None] | None:
    """(pid, start ticks or None) from a folder's owner file; None without a readable one."""
    try:
        pid, ticks = (int(v) for v in (folder / OWNER_FILE).read_text().split()[:2])
    except (OSError, ValueError):
        return None
    return pid, ticks or None


def remove_stale(root: Path | None = None) -> list[Path]:
    """Remove the launch folders under `root` (default: the temp folder) whose owner is dead.
    Folders without an owner file are left alone: they may be a launcher's that is starting."""
    removed = []
    for folder in Path(root or tempfile.gettempdir()).glob(f"{PREFIX}*"):
        owner = _owner(folder) if folder.is_dir() else None
        if owner is not None and not process_alive(*owner):
            shutil.rmtree(folder, ignore_errors=True)
            removed.append(folder)
    return removed


class LaunchDir:
    """A temporary folder owned by this process: `guard()` arms the janitor, `cleanup()` removes it."""

    def __init__(self, root: Path | None = None) -> None:
        self.path = Path(tempfile.mkdtemp(prefix=PREFIX, dir=root))
        pid = os.getpid()
        (self.path / OWNER_FILE).write_text(f"{pid} {process_start_ticks(pid) or 0}\n")
        self._janitor: subprocess.Popen | None = None
        self._finalizer = weakref.finalize(self, shutil.rmtree, str(self.path), True)  # never stopped

    def guard(self) -> None:
        """Start the janitor (once), which removes the folder when this process dies."""
        if self._janitor is None and self.path.is_dir():
            # its own session: a Ctrl-C to the terminal's group must not end it before the launcher
            self._janitor = subprocess.Popen([sys.executable, "-m", __name__, str(self.path)],
                                             stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                             start_new_session=True)

    def cleanup(self) -> None:
        self._finalizer()
        janitor, self._janitor = self._janitor, None
        if janitor is None:
            return
        janitor.stdin.close()  # end-of-file: it removes the (already removed) folder and exits
        try:
            janitor.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            janitor.kill()
            janitor.wait()


def janitor(folder: Path) -> None:
    """Wait for the launcher's end (end-of-file on stdin), then remove its folder."""
    sys.stdin.buffer.read()
    shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    janitor(Path(sys.argv[1]))
