"""Training with and without the stall retreat, one row per run (docs/RESULTS.md, "A stall
retreat"):

    python3 docs/results/retreat/rows.py a2      # or a3

Reads the runs without it from ../subgoal-rotation/ (the runs of "The bound on the subgoal's
rotation as the default") and those with it from this folder; the run files are those `learner
train` and `learner eval` write (episodes.csv, summary.json, validation.csv, eval.md), renamed
<run>.episodes.csv and so on (eval-best.md: `learner eval --run DIR`, the run's own retreat
setting).
"""
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "stratified"))
from rows import run_facts  # noqa: E402  (the stratified table's reading of a run)


def retreats_at_evaluation(md):
    if os.path.exists(md):
        for line in open(md):
            if line.startswith("Stall retreats per group"):
                return line.split(":")[1].strip().rstrip(".")
    return "-"


def row(kind, prefix):
    f = run_facts(prefix)
    if f is None:
        return None
    return "| %s | %d | %s | %d | %.1f %% | %.1f %% | %s | %s | %s | %s |" % (
        kind, f["summary"]["seed"], f["converge"], f["summary"]["episodes"], f["insertions_pct"],
        f["summary"]["collision_percentage"], f["best"], f["evaluated"], f["every"],
        retreats_at_evaluation(prefix + ".eval-best.md"),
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
