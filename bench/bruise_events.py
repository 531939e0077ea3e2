"""Which grasps bruised the fruit: every rise of the true bruised surface in evaluations.

Reads the ``records.jsonl`` of `dexfruit evaluate` folders and lists, per regrasp series,
each grasp after which the bruised surface grew (the series' fruit keeps its damage), with
how that grasp ended (placed, knocked off, dropped in transit) and its peak finger force;
then the fresh fruit that were bruised at all. A squeeze that bruises shows up as a placed
grasp with a high peak force; a fall as a failure. Nothing is simulated here.

    python bench/bruise_events.py runs/eval/*
"""

from __future__ import annotations

import argparse
from pathlib import Path

from dexfruit.evaluation.report import read_records


def bruise_events(folder: Path) -> dict:
    """{"series": {size: [(grasp, outcome, bruise added %, peak N)]}, "fresh": [...]}."""
    records = read_records(folder)
    series: dict[str, list] = {}
    for size in dict.fromkeys(r["size"] for r in records):
        before = 0.0
        for r in (r for r in records if r["kind"] != "fresh" and r["size"] == size):
            if r["bruise_pct"] > before + 1e-6:
                event = (r["episode"], r["failure"] or "placed", r["bruise_pct"] - before)
                series.setdefault(size, []).append((*event, max(r["max_contact_force_n"])))
            before = r["bruise_pct"]
    fresh = [
        (r["size"], r["seed"], r["failure"] or "placed", r["bruise_pct"])
        for r in records
        if r["kind"] == "fresh" and r["bruise_pct"] > 0
    ]
    return {"series": series, "fresh": fresh}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folders", nargs="+", type=Path, help="`dexfruit evaluate` folders")
    args = parser.parse_args()
    for folder in args.folders:
        try:
            events = bruise_events(folder)
        except ValueError as error:
            raise SystemExit(f"bruise_events: {error}") from None
        print(f"{folder}:")
        for size, rises in events["series"].items():
            for grasp, outcome, added, peak in rises:
                print(
                    f"  {size} series, grasp {grasp}: +{added:.2f} % ({outcome}, peak {peak:.2f} N)"
                )
        for size, seed, outcome, pct in events["fresh"]:
            print(f"  fresh {size} fruit, seed {seed}: {pct:.2f} % ({outcome})")
        if not events["series"] and not events["fresh"]:
            print("  nothing bruised")


if __name__ == "__main__":
    main()
