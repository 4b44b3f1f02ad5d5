"""Policies trained without the stall retreat, evaluated as they trained and with it, one row per
run (docs/RESULTS.md, "The stall retreat at evaluation only"):

    python3 docs/results/retreat/eval_only.py

Reads eval-only/<run>.r20.md (`learner eval --run DIR --retreat-after-steps 20` for runs that
trained with `after_steps = 0`, or plain `learner eval --run DIR` for runs at the defaults) and,
for the same policy without the retreat, the first of eval-only/<run>.r0.md,
../subgoal-rotation/<run>.eval-best.md and ../keep/<run>.eval-best.md that exists.
"""
import glob
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "stratified"))
from rows import evaluated  # noqa: E402  (the stratified table's reading of an eval.md)

ORDER = {"a2": 0, "a3": 1, "a4": 2, "usb": 3, "plug": 4}


def as_trained(run):
    for path in (
        os.path.join(HERE, "eval-only", run + ".r0.md"),
        os.path.join(HERE, "..", "subgoal-rotation", run + ".eval-best.md"),
        os.path.join(HERE, "..", "keep", run + ".eval-best.md"),
    ):
        ev = evaluated(path)
        if ev is not None:
            return ev
    return None


def shown(ev):
    return "%.2f (%s)" % (ev[0], ", ".join("%.2f" % x for x in ev[1]))


def every_group(ev):
    return "yes" if min(ev[1]) >= 0.9 else "no"


def main():
    print("| run (trained without the retreat) | evaluated without it (groups 1-4) | with it | every group >= 0.90 without / with |")
    print("| --- | --- | --- | --- |")
    runs = []
    for path in glob.glob(os.path.join(HERE, "eval-only", "*.r20.md")):
        run = os.path.basename(path)[: -len(".r20.md")]
        if "-cap5-" in run or run.startswith("plug-off-"):
            runs.append(run)
    for run in sorted(runs, key=lambda r: (ORDER[r.split("-")[0]], r)):
        off = as_trained(run)
        on = evaluated(os.path.join(HERE, "eval-only", run + ".r20.md"))
        if off is None or on is None:
            continue
        print("| %s | %s | %s | %s / %s |" % (run, shown(off), shown(on), every_group(off), every_group(on)))


if __name__ == "__main__":
    main()
