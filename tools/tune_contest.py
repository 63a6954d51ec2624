"""Print the fair contest's table from six ``fleet tune`` directories (docs/tuning.md).

    .venv/bin/python tools/tune_contest.py DIR [TRIALS]

reads ``DIR/{pid,asmc,sgasmc}-ARM/history.json`` for every ARM present (e.g. ``cbf``, ``off``)
and, for each study, takes its first TRIALS trials by number (default: as many as the shortest
study of that arm completed, so every law is judged on the same budget even if a study was
stopped early). A study with no feasible trial shows its least-violating one instead.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from sitl_bridge.fleet.tune.objective import best

LAWS = ("pid", "asmc", "sgasmc")


def _history(root: Path, law: str, safety: str) -> list[dict]:
    path = root / f"{law}-{safety}" / "history.json"
    return json.loads(path.read_text())["trials"] if path.is_file() else []


def _violation(trial: dict) -> float:
    return sum(max(c, 0.0) for c in trial["constraints"])


def _row(law: str, safety: str, trials: list[dict]) -> str:
    first = next((t for t in trials if t["number"] == 0 and t["state"] == "COMPLETE"), None)
    top = best(trials)
    feasible = sum(1 for t in trials if t.get("feasible"))
    own = f"{first['iae']:.3f} ({'ok' if first['feasible'] else 'infeasible'})" if first else "-"
    if top is None:
        done = [t for t in trials if t["state"] == "COMPLETE"]
        if not done:
            return f"| {law.upper()} | {safety} | {len(trials)} | 0 | {own} | none | | | | |"
        top = min(done, key=_violation)
        label = f"none (least violating #{top['number']}: {top['iae']:.3f})"
        return _cells(law, safety, trials, feasible, own, label, top)
    return _cells(law, safety, trials, feasible, own, f"**{top['iae']:.3f}**", top)


def _cells(law, safety, trials, feasible, own, label, top) -> str:
    params = ", ".join(f"{k} {v:.3g}" for k, v in top["params"].items())
    return (
        f"| {law.upper()} | {safety} | {len(trials)} | {feasible} | {own} | {label} | "
        f"{top['scenarios']['mission']['iae']:.3f} | {top['min_separation_m']:.3f} | "
        f"{top['saturated_fraction']:.3f} | {params} |"
    )


def main(argv: list[str]) -> int:
    root = Path(argv[0])
    arms = sorted({p.parent.name.split("-", 1)[1] for p in root.glob("*-*/history.json")})
    print(
        "| law | filter | trials | feasible | fleet file's gains: mean IAE | tuned: mean IAE | "
        "mission IAE | min sep. [m] | saturated | tuned gains |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for arm in arms:
        studies = {law: _history(root, law, arm) for law in LAWS}
        done = [len(t) for t in studies.values() if t]
        budget = int(argv[1]) if len(argv) > 1 else min(done, default=0)
        for law, trials in studies.items():
            print(_row(law, arm, [t for t in trials if t["number"] < budget]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
