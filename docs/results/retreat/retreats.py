"""Where the stall retreats of a `learner eval --trace` happen (docs/RESULTS.md, "A stall
retreat").

    python3 docs/results/retreat/retreats.py TRACE.csv [AFTER_STEPS]

Replays the retreat's stall detector ([retreat] defaults: force above 20 N, under 0.3 mm of
progress toward the goal over 10 steps, AFTER_STEPS (default 20) such steps in a row, the
subgoal held 10 steps, at most 3 per trial) over each trial's rows, and prints one row per
retreat: the trial, its end, the step, and where the TCP was (distance and angle to the goal,
goal minus TCP in x and z, the force). Then, per group, the retreats by distance to the goal.
"""
import csv
import sys
from collections import defaultdict


def value(row, key):
    text = row[key]
    return float(text) if text != "" else float("nan")


def retreats(rows, after, window=10, force_n=20.0, progress_mm=0.3, hold=10, most=3):
    found, dist, stalled, holding = [], [], 0, 0
    for i, row in enumerate(rows[1:], start=1):
        if holding > 0:
            holding -= 1
            if holding == 0:
                dist, stalled = [], 0
            continue
        d = value(row, "goal_mm")
        dist.append(d)
        dist = dist[-(window + 1):]
        force = sum(value(row, k) ** 2 for k in ("f_x", "f_y", "f_z")) ** 0.5
        stall = force > force_n and len(dist) == window + 1 and dist[0] - d < progress_mm
        stalled = stalled + 1 if stall else 0
        if stalled >= after and len(found) < most:
            found.append((i, row, force))
            stalled, holding = 0, hold
    return found


def main():
    path = sys.argv[1]
    after = int(sys.argv[2]) if len(sys.argv) > 2 else 20
    trials = defaultdict(list)
    with open(path) as f:
        for row in csv.DictReader(f):
            trials[(int(row["group"]), int(row["trial"]))].append(row)
    print("| group | trial | end | steps | retreat at step | goal mm | goal deg | goal x mm | goal z mm | force N |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    by_group = defaultdict(list)
    for (group, trial), rows in sorted(trials.items()):
        end = rows[-1]["end"] or "?"
        for i, row, force in retreats(rows, after):
            by_group[group].append(value(row, "goal_mm"))
            print(f"| {group} | {trial} | {end} | {len(rows) - 1} | {i} | {value(row, 'goal_mm'):.1f} | "
                  f"{value(row, 'goal_deg'):.1f} | {value(row, 'goal_x_mm'):.1f} | {value(row, 'goal_z_mm'):.1f} | {force:.0f} |")
    print()
    for g in sorted(by_group):
        d = sorted(by_group[g])
        print(f"group {g}: {len(d)} retreats, {sum(x < 5 for x in d)} within 5 mm of the goal, "
              f"distances {', '.join(f'{x:.1f}' for x in d)}")


if __name__ == "__main__":
    main()
