"""How far the subgoal is off the goal in y while USB's jig is in its recess, per trial outcome.

Reads a `learner eval --trace` CSV. A step counts as in the recess when the TCP is less than
20 mm above the goal (the recess is 21 mm deep). Per trial: the mean and the largest
|subgoal y - goal y| over those steps (the columns are relative to the TCP, so their difference
is the subgoal's own offset), the largest |t_x| (roll torque, Nm) and |f_y| (N). Prints the
medians over the trials of each outcome; trials that end before reaching the recess are counted
as `<outcome>_never`.

    python3 recess_subgoal_y.py trace.csv
"""

import collections
import csv
import statistics
import sys

IN_RECESS_MM = -20.0

rows = list(csv.DictReader(open(sys.argv[1])))
trials = collections.defaultdict(list)
for r in rows:
    trials[(r["group"], r["trial"])].append(r)
by_outcome = collections.defaultdict(list)
for steps in trials.values():
    end = steps[-1]["end"]
    inside = [r for r in steps if float(r["goal_z_mm"]) > IN_RECESS_MM and r["sub_y_mm"] != ""]
    if not inside:
        by_outcome[end + "_never"].append(None)
        continue
    off = [abs(float(r["sub_y_mm"]) - float(r["goal_y_mm"])) for r in inside]
    by_outcome[end].append(
        (
            statistics.mean(off),
            max(off),
            max(abs(float(r["t_x"])) for r in inside),
            max(abs(float(r["f_y"])) for r in inside),
        )
    )
for end, v in sorted(by_outcome.items()):
    if end.endswith("_never"):
        print(f"{end}: {len(v)} trials")
        continue
    med = [statistics.median(x[i] for x in v) for i in range(4)]
    print(
        f"{end}: {len(v)} trials; |subgoal y - goal y| mean {med[0]:.2f} mm, largest {med[1]:.2f} mm;"
        f" largest |t_x| {med[2]:.2f} Nm; largest |f_y| {med[3]:.1f} N (medians over trials)"
    )
