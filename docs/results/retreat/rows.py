"""Training with and without the stall retreat, one row per run (docs/RESULTS.md, "A stall
retreat"):

    python3 docs/results/retreat/rows.py a2      # or a3

Reads the runs without it from ../subgoal-rotation/ (the runs of "The bound on the subgoal's
rotation as the default") and those with it from this folder; the run files are those `learner
train` and `learner eval` write (episodes.csv, summary.json, validation.csv, eval.md), renamed
<run>.episodes.csv and so on (eval-best.md: `learner eval --run DIR`, the run's own retreat
setting).
"""
import csv
import json
import os
import re
import sys

HERE = os.path.dirname(os.path.abspath(__file__))


def evaluated(md):
    if not os.path.exists(md):
        return None
    groups, total, retreats = [], None, "-"
    for line in open(md):
        m = re.match(r"\| ([1-4]) \|.*?\| \d+ \| ([0-9.]+) \|", line)
        if m:
            groups.append(float(m.group(2)))
        if line.startswith("| all"):
            total = float(line.split("|")[5])
        if line.startswith("Stall retreats per group"):
            retreats = line.split(":")[1].strip().rstrip(".")
    return total, groups, retreats


def row(kind, prefix):
    if not os.path.exists(prefix + ".summary.json"):
        return None
    summary = json.load(open(prefix + ".summary.json"))
    episodes = list(csv.DictReader(open(prefix + ".episodes.csv")))
    insertions = sum(e["outcome"] == "success" for e in episodes)
    checks = list(csv.DictReader(open(prefix + ".validation.csv"))) if os.path.exists(prefix + ".validation.csv") else []
    bests = [c for c in checks if c["best"] == "true"]
    best = (
        "%s; %s of 80 (%s)" % (bests[-1]["end_step"], bests[-1]["successes"], ", ".join(bests[-1]["group_%d" % g] for g in range(1, 5)))
        if bests
        else "none"
    )
    ev = evaluated(prefix + ".eval-best.md")
    ev_text = "%.2f (%s)" % (ev[0], ", ".join("%.2f" % x for x in ev[1])) if ev else "-"
    every = "yes" if ev and min(ev[1]) >= 0.9 else "no"
    converge = summary["steps_to_converge"]
    return "| %s | %d | %s | %d | %.1f %% | %.1f %% | %s | %s | %s | %s |" % (
        kind, summary["seed"], "{:,}".format(converge) if converge else "not", summary["episodes"],
        100.0 * insertions / len(episodes), summary["collision_percentage"], best, ev_text, every,
        ev[2] if ev else "-",
    )


def main():
    task = sys.argv[1] if len(sys.argv) > 1 else "a2"
    print("| retreat | seed | steps to 0.9 | episodes | insertions | collisions | best: step; check (groups 1-4) | evaluated (groups 1-4) | every group >= 0.90 | retreats at evaluation (groups 1-4) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for seed in range(5):
        for kind, prefix in (
            ("off", os.path.join(HERE, "..", "subgoal-rotation", "%s-cap5-s%d" % (task, seed))),
            ("on", os.path.join(HERE, "%s-retreat-s%d" % (task, seed))),
        ):
            r = row(kind, prefix)
            if r:
                print(r)


if __name__ == "__main__":
    main()
