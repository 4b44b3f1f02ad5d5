"""Stratified against uniform training starts, one row per run (docs/RESULTS.md, "Stratified
training starts"):

    python3 docs/results/stratified/rows.py a2      # or a3

Reads the uniform runs from ../subgoal-rotation/ (the runs of "The bound on the subgoal's rotation
as the default") and the stratified ones from this folder; the run files are those `learner train`
and `learner eval` write (episodes.csv, summary.json, validation.csv, eval.md), renamed
<run>.episodes.csv and so on.
"""
import csv
import json
import os
import re
import sys
from collections import Counter

HERE = os.path.dirname(os.path.abspath(__file__))


def evaluated(md):
    if not os.path.exists(md):
        return None
    groups, total = [], None
    for line in open(md):
        m = re.match(r"\| ([1-4]) \|.*?\| \d+ \| ([0-9.]+) \|", line)
        if m:
            groups.append(float(m.group(2)))
        if line.startswith("| all"):
            total = float(line.split("|")[5])
    return total, groups


def run_facts(prefix, episodes_of=None):
    """What the tables of this folder and ../retreat/ say of one run (None if it has no summary):
    its summary, episodes, insertion share, best check, evaluation and whether every group made it.
    `episodes_of` names another run's files for episodes.csv where this run's training was the
    same (a rerun that only validated differently)."""
    if not os.path.exists(prefix + ".summary.json"):
        return None
    summary = json.load(open(prefix + ".summary.json"))
    episodes = list(csv.DictReader(open((episodes_of or prefix) + ".episodes.csv")))
    insertions = sum(e["outcome"] == "success" for e in episodes)
    checks = list(csv.DictReader(open(prefix + ".validation.csv"))) if os.path.exists(prefix + ".validation.csv") else []
    bests = [c for c in checks if c["best"] == "true"]
    best = (
        "%s; %s of %s (%s)" % (bests[-1]["end_step"], bests[-1]["successes"], bests[-1]["trials"], ", ".join(bests[-1]["group_%d" % g] for g in range(1, 5)))
        if bests
        else "none"
    )
    ev = evaluated(prefix + ".eval-best.md")
    converge = summary["steps_to_converge"]
    return {
        "summary": summary,
        "episodes": episodes,
        "converge": "{:,}".format(converge) if converge else "not",
        "insertions_pct": 100.0 * insertions / len(episodes),
        "best": best,
        "evaluated": "%.2f (%s)" % (ev[0], ", ".join("%.2f" % x for x in ev[1])) if ev else "-",
        "every": "yes" if ev and min(ev[1]) >= 0.9 else "no",
    }


def row(kind, prefix):
    f = run_facts(prefix)
    if f is None:
        return None
    per_group = Counter(e["start_group"] for e in f["episodes"])
    return "| %s | %d | %s | %d (%s) | %.1f %% | %.1f %% | %s | %s | %s |" % (
        kind, f["summary"]["seed"], f["converge"], f["summary"]["episodes"],
        ", ".join(str(per_group[str(g)]) for g in range(1, 5)), f["insertions_pct"],
        f["summary"]["collision_percentage"], f["best"], f["evaluated"], f["every"],
    )


def main():
    task = sys.argv[1] if len(sys.argv) > 1 else "a2"
    print("| starts | seed | steps to 0.9 | episodes (groups 1-4) | insertions | collisions | best: step; check (groups 1-4) | evaluated (groups 1-4) | every group >= 0.90 |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for seed in range(5):
        for kind, prefix in (
            ("uniform", os.path.join(HERE, "..", "subgoal-rotation", "%s-cap5-s%d" % (task, seed))),
            ("stratified", os.path.join(HERE, "%s-strat-s%d" % (task, seed))),
        ):
            r = row(kind, prefix)
            if r:
                print(r)


if __name__ == "__main__":
    main()
