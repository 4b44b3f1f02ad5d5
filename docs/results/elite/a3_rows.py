"""A3 with elite proposals that forget a released vector, against A3 at its config without them,
one row per run (docs/RESULTS.md, "Elite proposals on A3"):

    python3 docs/results/elite/a3_rows.py        # a4: A4 seeds 0 and 2 at its config with them

Reads the runs with elite proposals (a3-elite-forget.toml) from this folder and those without them
(configs/learner-a3.toml as it is: the stall retreat in training) from ../retreat/ (a3-retreat-sS).
The run files are those `learner train` and `learner eval` write (episodes.csv, summary.json,
validation.csv, eval.md), renamed <run>.episodes.csv and so on.
"""
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "stratified"))
from rows import run_facts  # noqa: E402  (the stratified table's reading of a run)


HEADER = (
    "| seed | run | steps to 0.9 | episodes | releases | insertions | collisions | best: step; check (groups 1-4) | evaluated (groups 1-4) | every group >= 0.90 |\n"
    "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
)


def row(kind, seed, prefix):
    f = run_facts(prefix)
    if f is None:
        return None, None
    line = "| %d | %s | %s | %d | %d | %.1f %% | %.1f %% | %s | %s | %s |" % (
        seed, kind, f["converge"], f["summary"]["episodes"], f["summary"]["algorithm1"]["releases"], f["insertions_pct"],
        f["summary"]["collision_percentage"], f["best"], f["evaluated"], f["every"],
    )
    return line, f


def a4_rows():
    """A4 at configs/learner-a4.toml as it is (the retreat in training) with the forgetting elites
    (a4-retreat-elite-forget.toml), seeds 0 and 2, against ../retreat/a4-retreat-sS."""
    print(HEADER)
    for seed in range(5):
        elite, _ = row("elite", seed, os.path.join(HERE, "a4-retreat-elite-s%d" % seed))
        if elite is None:
            continue
        without, _ = row("without", seed, os.path.join(HERE, "..", "retreat", "a4-retreat-s%d" % seed))
        print(elite)
        print(without)


def main():
    if sys.argv[1:] == ["a4"]:
        return a4_rows()
    print(HEADER)
    tally = {"elite": [], "without": []}
    for seed in range(7):
        elite, fe = row("elite", seed, os.path.join(HERE, "a3-elite-s%d" % seed))
        if elite is None:
            continue
        without, fw = row("without", seed, os.path.join(HERE, "..", "retreat", "a3-retreat-s%d" % seed))
        print(elite)
        print(without)
        tally["elite"].append(fe)
        tally["without"].append(fw)
    for kind, facts in tally.items():
        n = len(facts)
        converged = sum(1 for f in facts if f["summary"]["steps_to_converge"] is not None)
        every = sum(1 for f in facts if f["every"] == "yes" or f["every"] == "**yes**")
        coll = sum(f["summary"]["collision_percentage"] for f in facts) / max(n, 1)
        evaluated = [float(f["evaluated"].split()[0]) for f in facts if f["evaluated"] != "-"]
        mean = sum(evaluated) / max(len(evaluated), 1)
        print("%s: %d runs, converged %d, every group >= 0.90 in %d, collisions %.1f %%, evaluated mean %.2f, lowest %.2f" % (kind, n, converged, every, coll, mean, min(evaluated, default=float("nan"))))


if __name__ == "__main__":
    main()
