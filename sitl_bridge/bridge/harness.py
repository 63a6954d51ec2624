"""Start a ``sitl-bridge`` process, wait until it is ready, stop it cleanly (tests, ``fleet``).

The child's stdout is read until its ``sitl-bridge: ready`` line; stderr goes to a file so a long
run cannot block on a full pipe. :meth:`BridgeProcess.stop` sends SIGINT (the bridge then closes
its sockets and flushes its files), waits, and kills only if it must.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

READY = "sitl-bridge: ready"


class BridgeProcess:
    """One running bridge; use as a context manager so it is always stopped."""

    def __init__(self, args: list[str], cwd: Path | None = None, env: dict | None = None) -> None:
        self.args = [sys.executable, "-m", "sitl_bridge.cli", *args]
        self.cwd = cwd
        self.env = {**os.environ, **(env or {})}
        self.proc: subprocess.Popen | None = None
        self.stdout_lines: list[str] = []
        self._stderr = tempfile.NamedTemporaryFile(  # noqa: SIM115 - lives as long as the child
            "w+", prefix="sitl-bridge-", suffix=".err", delete=False
        )
        self._stderr_text = ""
        self._ready = threading.Event()
        self._reader: threading.Thread | None = None

    def start(self, timeout: float = 120.0) -> BridgeProcess:
        self.proc = subprocess.Popen(
            self.args,
            cwd=self.cwd,
            env=self.env,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._stderr,
            text=True,
            start_new_session=True,
        )
        self._reader = threading.Thread(target=self._read_stdout, daemon=True)
        self._reader.start()
        deadline = time.monotonic() + timeout
        while not self._ready.wait(0.1):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                err = self.stderr()
                self.close()
                raise RuntimeError(f"sitl-bridge did not become ready: {err.strip()[-2000:]}")
        return self

    def _read_stdout(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            self.stdout_lines.append(line.rstrip("\n"))
            if line.startswith(READY):
                self._ready.set()

    def tell(self, line: str) -> bool:
        """One control line to the bridge's stdin (``--mission-zero stdin``); False if gone."""
        proc = self.proc
        if proc is None or proc.stdin is None or proc.poll() is not None:
            return False
        try:
            proc.stdin.write(line)
            proc.stdin.flush()
        except (BrokenPipeError, OSError, ValueError):
            return False
        return True

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def stderr(self) -> str:
        """Everything the bridge wrote to stderr so far (kept after :meth:`close`)."""
        if self._stderr.closed:
            return self._stderr_text
        self._stderr.flush()
        return Path(self._stderr.name).read_text(errors="replace")

    def stop(self, timeout: float = 20.0) -> int | None:
        """SIGINT, then SIGKILL after ``timeout``; returns the exit status."""
        proc = self.proc
        if proc is None:
            return None
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
        if self._reader is not None:
            self._reader.join(2)
        if proc.stdin is not None and not proc.stdin.closed:
            with contextlib.suppress(OSError):
                proc.stdin.close()  # the control pipe of --mission-zero stdin: no fd left behind
        return proc.returncode

    def close(self) -> None:
        self.stop()
        if self._stderr.closed:
            return
        self._stderr_text = self.stderr()
        self._stderr.close()
        Path(self._stderr.name).unlink(missing_ok=True)

    def __enter__(self) -> BridgeProcess:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()
