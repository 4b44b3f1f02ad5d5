#!/usr/bin/env python3
"""Where and how the collisions of a `learner eval --trace` CSV happen: the breakdown behind
docs/RESULTS.md, "A2 with 80 validation episodes, and where USB's collisions
happen" (2026-12-21, evening).

    learner eval --run runs/usb-val80-s4 --trace s4.csv
    python3 docs/results/usb-plug/trace_contacts.py s4.csv [--limit 40,40,40,3,3,3]

For every trial that ends in a collision: its start (distance, angle, x behind and z above the
target), the step of its first contact (|f| >= 5 N), where the TCP was then, its velocity there,
the steps from that contact to the end, the wrench component over the limit, and the selection
the policy held on z at the end (1: position control, -1: force control). Then every trial by
where its first contact is: low (less than 10 mm above the target: the plug is already in the
recess) or high (on the top, beside the recess), with outcomes, mean start offset and contact
point; and, per start-pose group, the peak |f_z| of the successful trials, which says how close
to the limit a success goes; and every trial by its start's x behind the target, in 3 mm bins
(the last open-ended). The default limit is usb's `max_wrench`.
"""
import csv
import statistics
import sys
from collections import defaultdict

CONTACT_N = 5.0
LOW_CONTACT_MM = 10.0
COMPONENTS = ["f_x", "f_y", "f_z", "t_x", "t_y", "t_z"]


def trials(path):
    by_trial = defaultdict(list)
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            by_trial[(int(row["group"]), int(row["trial"]))].append(row)
    return dict(sorted(by_trial.items()))


def value(row, key):
    return float(row[key]) if row[key] else 0.0


def force(row):
    return sum(value(row, c) ** 2 for c in COMPONENTS[:3]) ** 0.5


def mean(key, rows, sign=1.0, absolute=False):
    vals = [sign * value(r, key) for r in rows if r is not None]
    vals = [abs(v) for v in vals] if absolute else vals
    return statistics.mean(vals) if vals else float("nan")


def main():
    args = sys.argv[1:]
    limit = [40.0, 40.0, 40.0, 3.0, 3.0, 3.0]
    if "--limit" in args:
        i = args.index("--limit")
        limit = [float(v) for v in args[i + 1].split(",")]
        del args[i : i + 2]
    if len(args) != 1 or len(limit) != 6:
        sys.exit("usage: trace_contacts.py TRACE.csv [--limit fx,fy,fz,tx,ty,tz]")
    by_trial = trials(args[0])
    print("collisions: group/trial, start (mm, deg; x behind, z above), first contact (step; x, z;"
          " velocity x, z mm/s), steps to the end, over the limit, s_z at the end")
    peaks = defaultdict(list)
    classes = defaultdict(list)
    for (group, trial), rows in by_trial.items():
        end = rows[-1]["end"]
        first_contact = next((r for r in rows[1:] if force(r) >= CONTACT_N), None)
        if first_contact is None:
            where = "none"
        elif -value(first_contact, "goal_z_mm") < LOW_CONTACT_MM:
            where = "low"
        else:
            where = "high"
        classes[where].append((end, rows[0], first_contact))
        if end == "success":
            peaks[group].append(max(abs(value(r, "f_z")) for r in rows))
        if end != "collision":
            continue
        first = rows[0]
        contact = first_contact or rows[-1]
        last = rows[-1]
        over = [c for c, lim in zip(COMPONENTS, limit) if abs(value(last, c)) >= lim]
        print(
            f"  {group}/{trial}: {value(first, 'goal_mm'):.1f} mm {value(first, 'goal_deg'):.1f} deg"
            f" ({value(first, 'goal_x_mm'):.1f}, {-value(first, 'goal_z_mm'):.1f});"
            f" step {contact['step']} ({value(contact, 'goal_x_mm'):.1f}, {-value(contact, 'goal_z_mm'):.1f};"
            f" {value(contact, 'v_x_mm_s'):.1f}, {value(contact, 'v_z_mm_s'):.1f});"
            f" {int(last['step']) - int(contact['step'])} steps;"
            f" {', '.join(f'{c} {value(last, c):.1f}' for c in over) or 'crossed inside the step (the last row is after the back-off)'};"
            f" s_z {value(last, 's_z'):.2f}"
        )
    print("first contact: where, trials, successes, collisions, mean start (x behind, z above, |y|,"
          " deg), mean contact point (x, z), mean contact step")
    for where in ("low", "high", "none"):
        c = classes.get(where)
        if not c:
            continue
        starts = [s for _, s, _ in c]
        contacts = [k for _, _, k in c]
        steps = [int(k["step"]) for k in contacts if k is not None]
        print(
            f"  {where}: {len(c)}, {sum(e == 'success' for e, _, _ in c)},"
            f" {sum(e == 'collision' for e, _, _ in c)};"
            f" ({mean('goal_x_mm', starts):.1f}, {mean('goal_z_mm', starts, -1.0):.1f},"
            f" {mean('goal_y_mm', starts, absolute=True):.1f}, {mean('goal_deg', starts):.1f});"
            f" ({mean('goal_x_mm', contacts):.1f}, {mean('goal_z_mm', contacts, -1.0):.1f});"
            f" {statistics.mean(steps) if steps else float('nan'):.0f}"
        )
    print("by the start's x behind the target (3 mm bins): trials, successes, collisions")
    by_x = defaultdict(lambda: [0, 0, 0])
    for rows in by_trial.values():
        lower = min(int(value(rows[0], "goal_x_mm") // 3) * 3, 21)
        by_x[lower][0] += 1
        by_x[lower][1] += rows[-1]["end"] == "success"
        by_x[lower][2] += rows[-1]["end"] == "collision"
    for lower in sorted(by_x):
        upper = f"{lower + 3}" if lower < 21 else ""
        print(f"  {lower}-{upper} mm: {', '.join(str(n) for n in by_x[lower])}")
    print("successes: group, trials, peak |f_z| median and max (N)")
    for group in sorted(peaks):
        p = peaks[group]
        print(f"  {group}: {len(p)}, {statistics.median(p):.1f}, {max(p):.1f}")


if __name__ == "__main__":
    main()
