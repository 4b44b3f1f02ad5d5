"""Where the time-limit trials of a `learner eval --trace` stall (docs/RESULTS.md, "Stratified
training starts").

    python3 docs/results/stratified/trace_stalls.py TRACE.csv [GROUP]

One row per trial of GROUP (default: every group): its start (distance and angle to the goal,
and the goal's x offset from the TCP), its end, and its stalled steps: steps in contact (force
above 20 N) whose distance to the goal changed by less than 0.3 mm over the last 10 steps. The
last columns are where the trial ended (distance and angle to the goal, goal minus TCP in x and
z): a trial resting on the lip's top ends near 15 mm above the goal.
"""
import csv
import sys
from collections import defaultdict


def value(row, key):
    text = row[key]
    return float(text) if text != "" else float("nan")


def main():
    path = sys.argv[1]
    only = int(sys.argv[2]) if len(sys.argv) > 2 else None
    trials = defaultdict(list)
    with open(path) as f:
        for row in csv.DictReader(f):
            trials[(int(row["group"]), int(row["trial"]))].append(row)
    print("| group | trial | start mm | start deg | start goal x mm | end | steps | stalled steps | end mm | end deg | end goal x mm | end goal z mm |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for (group, trial), rows in sorted(trials.items()):
        if only is not None and group != only:
            continue
        stalled = 0
        for i in range(10, len(rows)):
            force = sum(value(rows[i], k) ** 2 for k in ("f_x", "f_y", "f_z")) ** 0.5
            moved = abs(value(rows[i], "goal_mm") - value(rows[i - 10], "goal_mm"))
            stalled += force > 20.0 and moved < 0.3
        start, end = rows[0], rows[-1]
        print(
            "| %d | %d | %.1f | %.1f | %.1f | %s | %d | %d | %.1f | %.1f | %.1f | %.1f |"
            % (group, trial, value(start, "goal_mm"), value(start, "goal_deg"), value(start, "goal_x_mm"),
               end["end"], len(rows) - 1, stalled, value(end, "goal_mm"), value(end, "goal_deg"),
               value(end, "goal_x_mm"), value(end, "goal_z_mm"))
        )


if __name__ == "__main__":
    main()
