"""Training with and without the stall retreat, one row per run (docs/RESULTS.md, "A stall
retreat"):

    python3 docs/results/retreat/rows.py a2      # or a3, a4, usb, plug

Reads the runs with it from this folder and those without it from where their task's config last
ran: A2, A3, A4 and USB from ../subgoal-rotation/ (the runs of "The bound on the subgoal's rotation
as the default" and of A4's and USB's sections on the bound), the plug from ../usb-plug/
(configs/learner-plug.toml: plug-val80-s1 and -s4 with its 80 validation episodes, the other seeds
plug-mean with 20; plug-val80-s1 is plug-mean-s1's training validated again, so its episodes are
plug-mean-s1's), and A3's seeds 5 and 6 without it from ../keep/. The run files are those
`learner train` and `learner eval` write (episodes.csv, summary.json, validation.csv, eval.md),
renamed <run>.episodes.csv and so on (eval-best.md: `learner eval --run DIR`, the run's own
retreat setting).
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


def without_retreat(task, seed):
    """The run without the retreat for a task and seed: (prefix, prefix of its episodes)."""
    if task != "plug":
        prefix = os.path.join(HERE, "..", "subgoal-rotation", "%s-cap5-s%d" % (task, seed))
        if not os.path.exists(prefix + ".summary.json"):
            # A3 seeds 5 and 6 were first trained in "Keeping a proven vector".
            prefix = os.path.join(HERE, "..", "keep", "%s-cap5-s%d" % (task, seed))
        return prefix, prefix
    plug = os.path.join(HERE, "..", "usb-plug")
    mean = os.path.join(plug, "plug-mean-s%d" % seed)
    val80 = os.path.join(plug, "plug-val80-s%d" % seed)
    if os.path.exists(val80 + ".summary.json"):
        return val80, (val80 if os.path.exists(val80 + ".episodes.csv") else mean)
    return mean, mean


def row(kind, prefix, episodes_of=None):
    f = run_facts(prefix, episodes_of)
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
    # Seeds 0-4 everywhere, 5 on the plug, 5 and 6 on A2 and A3; a seed without files is skipped.
    for seed in range(7):
        off, off_episodes = without_retreat(task, seed)
        on = os.path.join(HERE, "%s-retreat-s%d" % (task, seed))
        for r in (row("off", off, off_episodes), row("on", on)):
            if r:
                print(r)


if __name__ == "__main__":
    main()
