"""Copy a fleet file with every UDP port moved to a block starting at BASE (concurrent runs).

Vehicle k: companion MAVLink ``udpin:127.0.0.1:BASE+k``, the bridge's endpoint
``[sitl] bind_base_port = BASE+200``, mesh ``[mesh] base_port = BASE+400``; GCS links and MQTT
off. Everything else is kept. ``python tools/fleet_ports.py configs/paper.toml --base 31000
--out runs/paper-31000.toml``
"""

from __future__ import annotations

import argparse
import tomllib
from pathlib import Path

from sitl_bridge.toml_write import dumps


def moved(data: dict, base: int) -> dict:
    if not 1024 <= base <= 65000 - 400 - len(data["vehicles"]):
        raise SystemExit(f"fleet_ports: base {base} leaves the port range")
    for k, v in enumerate(data["vehicles"]):
        v["mavlink"] = f"udpin:127.0.0.1:{base + k}"
        v.pop("mesh", None)
    data["mesh"] = {**data.get("mesh", {}), "host": "127.0.0.1", "base_port": base + 400}
    data["sitl"] = {**data.get("sitl", {}), "bind_base_port": base + 200, "gcs": False}
    data.pop("mqtt", None)
    return data


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("config", type=Path)
    p.add_argument("--base", type=int, required=True)
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args()
    data = moved(tomllib.loads(a.config.read_text()), a.base)
    for table in data.values():  # relative key files stay readable from the copy's directory
        if isinstance(table, dict):
            for key in ("key_file", "signing_key_file"):
                if isinstance(table.get(key), str) and not Path(table[key]).is_absolute():
                    table[key] = str((a.config.parent / table[key]).resolve())
    n = len(data["vehicles"])
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(dumps(data, header=f"{a.config}, ports {a.base}..{a.base + 400 + n - 1}"))
    print(a.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
