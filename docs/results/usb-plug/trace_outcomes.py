#!/usr/bin/env python3
"""Outcomes of a `learner eval --trace` CSV by start pose: the breakdown behind docs/RESULTS.md,
"USB from A1's demonstrations over 5 seeds" (seed 3's failures).

    learner eval --run runs/usb-admp-cx10-s3 --trace s3.csv
    python3 docs/results/usb-plug/trace_outcomes.py s3.csv

Per trial it takes the first row's offset from the target (x behind it, |y| sideways, the angle
to the target orientation) and the last row's outcome and roll torque.
"""
import csv
import sys
from collections import defaultdict


def trials(path):
    by_trial = defaultdict(list)
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            by_trial[(row["group"], row["trial"])].append(row)
    for rows in by_trial.values():
        ends = [r["end"] for r in rows if r["end"]]
        yield {
            "x": float(rows[0]["goal_x_mm"]),
            "y": abs(float(rows[0]["goal_y_mm"])),
            "deg": float(rows[0]["goal_deg"]),
            "outcome": ends[-1] if ends else "running",
            "roll_torque": abs(float(rows[-1]["t_x"])),
        }


def table(name, results, key, edges):
    print(f"{name}: trials, successes, collisions")
    for lo, hi in zip(edges, edges[1:]):
        sel = [r for r in results if lo <= r[key] < hi]
        if sel:
            ok = sum(r["outcome"] == "success" for r in sel)
            hit = sum(r["outcome"] == "collision" for r in sel)
            print(f"  {lo:g}-{hi:g}: {len(sel)}, {ok}, {hit}")


def main():
    if len(sys.argv) != 2:
        sys.exit("usage: trace_outcomes.py TRACE.csv")
    results = list(trials(sys.argv[1]))
    counts = defaultdict(int)
    for r in results:
        counts[r["outcome"]] += 1
    print("outcomes:", dict(counts))
    table("x behind the target (mm)", results, "x", [0, 3, 6, 9, 12, 15, 18, 21, 24, 27, 30])
    table("sideways offset |y| (mm)", results, "y", [0, 2, 4, 6, 8, 12, 20])
    table("angle to the target orientation (deg)", results, "deg", [5, 10, 15, 20, 25, 30, 35])
    rolls = [r["roll_torque"] for r in results if r["outcome"] == "collision"]
    print(f"collisions ending with |roll torque| >= 1.5 Nm: {sum(t >= 1.5 for t in rolls)} of {len(rolls)}")


if __name__ == "__main__":
    main()
