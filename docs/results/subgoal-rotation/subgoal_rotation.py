#!/usr/bin/env python3
"""Largest subgoal rotation per trial of a `learner eval --trace` CSV, by outcome.

    python3 subgoal_rotation.py trace.csv [--above 5]

For every trial: the largest `sub_deg` (angle from the pose to the subgoal the controller
tracked) after the first 5 steps, the start's offsets from the goal, and the outcome; then per
outcome the count, how many trials exceed `--above` degrees and the range.
"""
import argparse
import collections
import csv

parser = argparse.ArgumentParser()
parser.add_argument("trace")
parser.add_argument("--above", type=float, default=5.0)
parser.add_argument("--trials", action="store_true", help="also print every trial")
args = parser.parse_args()

trials = collections.defaultdict(list)
with open(args.trace, newline="") as f:
    for row in csv.DictReader(f):
        trials[(int(row["group"]), int(row["trial"]))].append(row)

by_outcome = collections.defaultdict(list)
for key in sorted(trials):
    rows = trials[key]
    outcome = rows[-1]["end"] or "unfinished"
    largest = max((float(r["sub_deg"]) for r in rows[5:]), default=0.0)
    by_outcome[outcome].append(largest)
    if args.trials:
        start = rows[0]
        print(
            f"group {key[0]} trial {key[1]:2d} {outcome:10s} start {float(start['goal_mm']):5.1f} mm "
            f"{float(start['goal_deg']):5.1f} deg, y {float(start['goal_y_mm']):6.1f} mm: "
            f"largest subgoal rotation {largest:5.2f} deg"
        )
for outcome, values in sorted(by_outcome.items()):
    above = sum(v > args.above for v in values)
    print(
        f"{outcome:10s} {len(values):3d} trials, {above:3d} above {args.above:g} deg, "
        f"largest subgoal rotation {min(values):.2f}-{max(values):.2f} deg"
    )
