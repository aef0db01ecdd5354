"""A run directory as a unit: locked while a run writes it, never silently reused.

* A run takes an exclusive lock (``fcntl.flock`` on ``.lock`` inside the directory): a second run
  into the same directory is refused while the first one holds it.
* A directory that already holds a run (or anything else) is refused unless the run resumes it;
  with ``force`` the new run is written into a hidden sibling and swapped into place only once
  it is complete, so the old run stays whole until then, and stays whole if the new one fails.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
from pathlib import Path

from pfslam import results
from pfslam.errors import ConfigError, PfslamError

LOCK = ".lock"


def _describe(d: Path) -> str:
    try:
        state = json.loads((d / "status.json").read_text()).get("state", "?")
        return f"holds a run (status: {state})"
    except (OSError, ValueError):
        return "is not empty"


class RunDirectory:
    """Where a run writes: ``path`` while it runs, ``final`` once it is complete."""

    def __init__(self, path: Path, final: Path | None = None):
        self.path = path
        self.final = final or path
        self._fd: int | None = None

    # ------------------------------------------------------------------ opening
    @classmethod
    def open(cls, out_dir: str | Path | None, *, parent: str | Path, name: str | None,
             resume: bool = False, force: bool = False) -> "RunDirectory":
        """The run directory of a new run (or of the run to resume), locked."""
        if out_dir is None:
            rd = cls(results.new_run_dir(parent, name))
        else:
            target = Path(out_dir)
            if target.exists() and not target.is_dir():
                raise ConfigError(f"--out {target}: exists and is not a directory")
            if resume:
                rd = cls(target)
            elif target.is_dir() and any(p.name != LOCK for p in target.iterdir()):
                if not force:
                    raise ConfigError(f"--out {target}: {_describe(target)}; give another --out, "
                                      "or --force to replace it")
                cls(target)._lock()._unlock()  # refuse to replace a run still writing there
                partial = target.parent / f".{target.name}.partial-{os.getpid()}"
                if partial.exists():
                    shutil.rmtree(partial)
                rd = cls(partial, final=target)
            else:
                rd = cls(target)
            try:
                rd.path.mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise ConfigError(f"--out {rd.final}: cannot create it: {e.strerror or e}") from None
            if not os.access(rd.path, os.W_OK | os.X_OK):
                raise ConfigError(f"--out {rd.final}: not writable")
        return rd._lock()

    def _lock(self) -> "RunDirectory":
        import fcntl

        try:
            fd = os.open(self.path / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as e:
            raise ConfigError(f"{self.path}: cannot write in it: {e.strerror or e}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            os.close(fd)
            if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise PfslamError(f"{self.path}: another pfslam run is writing to this directory") from None
            raise
        self._fd = fd
        return self

    def _unlock(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor releases the lock
            self._fd = None

    # ------------------------------------------------------------------ closing
    def commit(self) -> Path:
        """Put a complete run in its final place (the swap of a forced run) and unlock it."""
        if self.final != self.path:
            trash = self.final.parent / f".{self.final.name}.replaced-{os.getpid()}"
            os.replace(self.final, trash)
            os.replace(self.path, self.final)
            shutil.rmtree(trash, ignore_errors=True)
            self.path = self.final
        self.close()
        return self.final

    def discard(self) -> None:
        """A forced run that failed: remove its partial sibling; the old run stays as it was."""
        if self.final != self.path:
            shutil.rmtree(self.path, ignore_errors=True)
        self.close()

    def close(self) -> None:
        self._unlock()
