"""tools/proc_cpu.py, the one ``/proc/<pid>/stat`` reader of the tools and benchmarks.

Checked against the kernel's other account of the same CPU (``time.process_time``) and on a
process whose command name holds a space and a ``)``, which a naive split gets wrong.
"""

from __future__ import annotations

import importlib
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from tests.conftest import REPO
from tools.proc_cpu import process_cpu_s, stat


def test_cpu_seconds_agree_with_process_time():
    before_proc, before = process_cpu_s(os.getpid()), time.process_time()
    while time.process_time() - before < 0.3:  # CPU spent, however long the box makes it take
        sum(range(10_000))
    spent_proc, spent = process_cpu_s(os.getpid()) - before_proc, time.process_time() - before
    assert abs(spent_proc - spent) < 0.05, (spent_proc, spent)  # clock ticks are 10 ms


def test_a_command_name_with_a_paren_and_a_space_is_read_whole(tmp_path):
    odd = tmp_path / "sl) eep x"
    shutil.copy(shutil.which("sleep"), odd)
    child = subprocess.Popen([str(odd), "30"])
    try:
        name, fields = stat(child.pid)
        assert name == "sl) eep x"
        assert int(fields[1]) == os.getpid()  # the parent pid: the fields were not shifted
        assert fields[0] in "RSD" and process_cpu_s(child.pid) >= 0.0
    finally:
        child.kill()
        child.wait()


def test_companion_cpu_reads_a_companion_through_it(monkeypatch):
    monkeypatch.syspath_prepend(str(REPO / "tools"))  # as when it runs as a script
    tool = importlib.import_module("companion_cpu")
    code = "import sys; sys.stdin.read()"
    child = subprocess.Popen(
        [sys.executable, "-c", code, "companion.cli", "--config", "/x/a.toml", "--vehicle", "L1"],
        stdin=subprocess.PIPE,
    )
    try:
        deadline = time.monotonic() + 10.0  # until it has exec'd (a fork shows the parent's argv)
        while b"companion.cli" not in Path(f"/proc/{child.pid}/cmdline").read_bytes():
            assert time.monotonic() < deadline, "the child never exec'd"
            time.sleep(0.01)
        label, cpu = tool._companion(str(child.pid))
        assert label == "a.toml:L1" and cpu >= 0.0
        assert tool._companion(str(os.getpid())) is None  # not a companion
    finally:
        child.communicate(b"")
