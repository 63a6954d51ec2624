"""Run the harnesses: ``python -m tests.fuzz.campaign [--seconds S] [--out DIR] [NAME...]``.

``make fuzz`` runs each harness for ``FUZZ_SECONDS`` (new corpus entries under ``DIR/NAME``,
crash inputs under ``DIR/crashes``); ``tests/unit/test_fuzz_pass.py`` builds the short
fixed-seed pass from :func:`command`. The repository's seed corpus is read, never written
(libFuzzer writes to the first corpus folder only).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
HARNESSES = ("mesh", "mavlink", "fleet_file", "command", "bridge")
INPUT_TIMEOUT_S = 60
"""One input running longer than this is a hang, reported like a crash."""


def command(name: str, work: Path, crashes: Path, *options: str) -> list[str]:
    """The libFuzzer command line of one harness (``options``: ``-runs=N``, ``-seed=S`` ...)."""
    out = [sys.executable, str(HERE / f"fuzz_{name}.py")]
    words = HERE / f"{name}.dict"
    if words.exists():
        out.append(f"-dict={words}")
    out += [
        f"-timeout={INPUT_TIMEOUT_S}",
        "-rss_limit_mb=2048",
        f"-artifact_prefix={crashes}/{name}-",
        *options,
        str(work),
        str(HERE / "corpus" / name),
    ]
    return out


def environment() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    env["PYTHONHASHSEED"] = "0"
    return env


def crash_files(crashes: Path, name: str) -> list[Path]:
    return sorted(p for p in crashes.glob(f"{name}-*") if p.is_file())


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.fuzz.campaign")
    parser.add_argument("names", nargs="*", metavar="NAME", help=", ".join(HARNESSES))
    parser.add_argument("--seconds", type=int, default=300, help="per harness (default 300)")
    parser.add_argument("--out", type=Path, default=ROOT / "runs" / "fuzz")
    args = parser.parse_args(argv)
    unknown = sorted(set(args.names) - set(HARNESSES))
    if unknown:
        parser.error(f"unknown harness {unknown[0]!r} (known: {', '.join(HARNESSES)})")
    crashes = args.out / "crashes"
    crashes.mkdir(parents=True, exist_ok=True)
    failed = []
    for name in args.names or HARNESSES:
        work = args.out / name
        work.mkdir(parents=True, exist_ok=True)
        seen = set(crash_files(crashes, name))
        cmd = command(name, work, crashes, f"-max_total_time={args.seconds}")
        print(f"fuzz {name}: {args.seconds} s", flush=True)
        proc = subprocess.run(cmd, cwd=ROOT, env=environment(), check=False)
        new = [p for p in crash_files(crashes, name) if p not in seen]
        if proc.returncode != 0 or new:
            failed.append(name)
            for p in new:
                print(f"fuzz {name}: crash input {p}", flush=True)
    if failed:
        print(f"fuzz: crashes in {', '.join(failed)} (inputs in {crashes})")
        return 1
    print("fuzz: no crash")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
