"""Write the seed corpus: ``python -m tests.fuzz.make_corpus`` (files under tests/fuzz/corpus/).

Seeds are made with the project's own encoders and pymavlink (and copied from configs/), so
they are real inputs; re-run after a wire format changes. Files named ``regress-*`` are crash
inputs the fuzzer found: kept, so that every pass replays them.
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

HARNESSES = ("mesh", "mavlink", "fleet_file", "command", "bridge")
CORPUS = Path(__file__).parent / "corpus"


def write(name: str) -> int:
    module = importlib.import_module(f"tests.fuzz.fuzz_{name}")
    folder = CORPUS / name
    folder.mkdir(parents=True, exist_ok=True)
    seeds = module.seeds()
    for old in folder.iterdir():
        if old.name not in seeds and not old.name.startswith("regress-"):
            old.unlink()
    for stem, data in seeds.items():
        (folder / stem).write_bytes(data)
    return len(seeds)


def main(argv: list[str]) -> int:
    for name in argv or HARNESSES:
        print(f"{name}: {write(name)} seeds in {CORPUS / name}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
