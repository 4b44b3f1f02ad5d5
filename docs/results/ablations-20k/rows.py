#!/usr/bin/env python3
"""Per-run and per-variant numbers of the ablation experiment (docs/RESULTS.md, "Ablations at
the defaults"), up to STEPS training steps, as Markdown.

    python3 rows.py DIR [STEPS]

DIR is an experiment run directory (`<DIR>/l-a2-<variant>-s<seed>/episodes.csv`) or this
folder's `runs/` copies (`<DIR>/l-a2-<variant>-s<seed>.episodes.csv`)."""
import csv
import os
import sys

VARIANTS = ["vanilla", "coupling-only", "omega-only", "admp", "admp-demos1", "admp-demos5",
            "admp-demos10", "admp-e2e"]


def read(root, run, what):
    for path in (f"{root}/{run}/{what}.csv", f"{root}/{run}.{what}.csv"):
        if os.path.exists(path):
            with open(path, newline="") as f:
                return list(csv.DictReader(f))
    return None


def main():
    root = sys.argv[1]
    steps = int(sys.argv[2]) if len(sys.argv) > 2 else 20000
    print("| variant | seed | steps to 0.9 | insertions / episodes | collisions % | last 20 | "
          "releases | validated best (20) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for variant in VARIANTS:
        total_succ = total_eps = 0
        for seed in range(3):
            run = f"l-a2-{variant}-s{seed}"
            eps = read(root, run, "episodes")
            if eps is None:
                print(f"| {variant} | {seed} | (missing) | | | | | |")
                continue
            eps = [r for r in eps if int(r["end_step"]) <= steps]
            conv = next((r["end_step"] for r in eps if float(r["success_rate_20"]) >= 0.9), "not")
            succ = sum(r["outcome"] == "success" for r in eps)
            coll = 100 * sum(r["outcome"] == "collision" for r in eps) / len(eps)
            releases = sum(a["dmp_frozen"] == "true" and b["dmp_frozen"] == "false"
                           for a, b in zip(eps, eps[1:]))
            checks = [r for r in (read(root, run, "validation") or [])
                      if int(r["end_step"]) <= steps]
            best = f"{max(float(r['success_rate']) for r in checks):.2f}" if checks else "no check"
            total_succ += succ
            total_eps += len(eps)
            print(f"| {variant} | {seed} | {conv} | {succ} / {len(eps)} | {coll:.1f} | "
                  f"{float(eps[-1]['success_rate_20']):.2f} | {releases} | {best} |")
        if total_eps:
            print(f"| {variant} | all | | {total_succ} / {total_eps} "
                  f"({100 * total_succ / total_eps:.1f} %) | | | | |")


if __name__ == "__main__":
    main()
