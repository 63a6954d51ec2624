"""The short fixed-seed fuzz pass of ``make test``: every harness of tests/fuzz/ over its seed
corpus (crash inputs found earlier included), then a bounded number of mutations.

Each harness runs as its own process, as ``make fuzz`` runs it; a crash fails the test with
the path of the input that caused it (replay: ``python tests/fuzz/fuzz_NAME.py PATH``).
atheris is a hard dependency: the pass never skips.
"""

from __future__ import annotations

import subprocess

import atheris  # noqa: F401  (imported so that a missing atheris fails here, loudly)
import pytest

from tests.fuzz import campaign

SEED = 20251217
RUNS = {"mesh": 1500, "mavlink": 150, "fleet_file": 400, "command": 4000, "bridge": 40}
"""Executions per harness, seed corpus included (sized for a few seconds each on an idle box)."""


@pytest.mark.parametrize("name", campaign.HARNESSES)
def test_fixed_seed_fuzz_pass_finds_no_crash(name, tmp_path):
    crashes = tmp_path / "crashes"
    crashes.mkdir()
    work = tmp_path / "corpus"
    work.mkdir()
    cmd = campaign.command(name, work, crashes, f"-runs={RUNS[name]}", f"-seed={SEED}")
    proc = subprocess.run(
        cmd,
        cwd=campaign.ROOT,
        env=campaign.environment(),
        capture_output=True,
        text=True,
        timeout=280,
        check=False,
    )
    found = campaign.crash_files(crashes, name)
    tail = "\n".join(line for line in proc.stderr.splitlines() if "INFO:" not in line)[-3000:]
    assert not found and proc.returncode == 0, (
        f"fuzz {name}: exit {proc.returncode}, crash input {[str(p) for p in found]}\n{tail}"
    )
    assert f"Done {RUNS[name]} runs" in proc.stderr, tail
