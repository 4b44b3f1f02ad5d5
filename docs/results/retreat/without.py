"""Policies trained with the stall retreat, evaluated with it and without it, one row per run
(docs/RESULTS.md, "The stall retreat on A4, USB and the plug"):

    python3 docs/results/retreat/without.py

Reads <run>.eval-best.md (`learner eval --run DIR`: with the retreat, as the run trained) from
this folder and eval-only/<run>.r0.md (`learner eval --run DIR --retreat-after-steps 0`: the same
trials without it) for every run that has both.
"""
import glob
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "stratified"))
from rows import evaluated  # noqa: E402  (the stratified table's reading of an eval.md)


def shown(ev):
    return "%.2f (%s)" % (ev[0], ", ".join("%.2f" % x for x in ev[1]))


def main():
    print("| run (trained with the retreat) | evaluated with it (groups 1-4) | without it | every group >= 0.90 with / without |")
    print("| --- | --- | --- | --- |")
    order = {"a2": 0, "a3": 1, "a4": 2, "usb": 3, "plug": 4}
    runs = [os.path.basename(p)[: -len(".r0.md")] for p in glob.glob(os.path.join(HERE, "eval-only", "*-retreat-s*.r0.md"))]
    for run in sorted(runs, key=lambda r: (order[r.split("-")[0]], r)):
        on = evaluated(os.path.join(HERE, run + ".eval-best.md"))
        off = evaluated(os.path.join(HERE, "eval-only", run + ".r0.md"))
        if on and off:
            every = lambda ev: "yes" if min(ev[1]) >= 0.9 else "no"  # noqa: E731
            print("| %s | %s | %s | %s / %s |" % (run, shown(on), shown(off), every(on), every(off)))


if __name__ == "__main__":
    main()
