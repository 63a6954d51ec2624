"""Finding and removing what a run left behind (namespaces, root links, their processes).

Deleting a namespace takes its veths, bridge and nft tables with it; the root end of an
autopilot link is deleted explicitly first (namespace teardown is asynchronous in the kernel,
so waiting for it would leave the root link visible for a moment). Processes still inside a
namespace would keep it alive after ``ip netns del``, so they are killed first.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field

from sitl_bridge.impairment import names
from sitl_bridge.impairment.netns import NETNS_DIR
from sitl_bridge.impairment.processes import kill_pids, pids_in
from sitl_bridge.impairment.system import ImpairmentError, batch, run


@dataclass
class Leftovers:
    namespaces: list[str] = field(default_factory=list)
    links: list[str] = field(default_factory=list)

    def __bool__(self) -> bool:
        return bool(self.namespaces or self.links)


def list_namespaces() -> list[str]:
    try:
        return sorted(os.listdir(NETNS_DIR))
    except FileNotFoundError:
        return []


def list_root_links() -> list[str]:
    return [e["ifname"] for e in json.loads(run(["ip", "-j", "link", "show"]) or "[]")]


def find(run_id: str | None = None, prefix: str = names.PREFIX) -> dict[str, Leftovers]:
    """Objects named by this package, grouped by run id (only ``run_id``'s if given)."""
    out: dict[str, Leftovers] = {}
    for kind, items in (("namespaces", list_namespaces()), ("links", list_root_links())):
        for name in items:
            rid = names.parse(name.split("@")[0], prefix)
            if rid is None or (run_id is not None and rid != run_id):
                continue
            getattr(out.setdefault(rid, Leftovers()), kind).append(name.split("@")[0])
    return out


def remove(namespaces: Sequence[str], links: Sequence[str]) -> None:
    """Kill what runs inside, delete root links, then the namespaces; checks they are gone."""
    pids = [p for ns in namespaces for p in pids_in(ns)]
    survivors = kill_pids(pids)
    if survivors:
        raise ImpairmentError(f"processes {survivors} in {namespaces[0]}... would not die")
    batch(["ip"], [f"link del {link}" for link in links], force=True)
    batch(["ip"], [f"netns del {ns}" for ns in namespaces], force=True)
    present = set(list_namespaces())
    present_links = set(list_root_links())
    stuck = [ns for ns in namespaces if ns in present] + [
        link for link in links if link in present_links
    ]
    if stuck:
        raise ImpairmentError(f"could not remove {', '.join(stuck)}")


def cleanup_leftovers(prefix: str = names.PREFIX) -> list[str]:
    """Remove every run's leftovers whose owner is dead; live runs (locked) are left alone.

    Safe while other engineers' topologies run: ownership is an flock the kernel releases when
    the owner dies. Returns the names removed.
    """
    removed: list[str] = []
    with names.allocation_lock():
        for rid, left in sorted(find(prefix=prefix).items()):
            with names.if_dead(rid) as dead:
                if not dead:
                    continue
                remove(left.namespaces, left.links)
                removed += left.namespaces + left.links
        _stale_locks()
    return removed


def _stale_locks() -> None:
    """Lock files of dead owners whose objects are already gone."""
    try:
        entries = os.listdir(names.LOCK_DIR)
    except FileNotFoundError:
        return
    for entry in entries:
        rid = entry.removesuffix(".lock")
        if entry.endswith(".lock") and not entry.startswith("."):
            with names.if_dead(rid):
                pass  # if_dead unlinks the file when it can take the lock
