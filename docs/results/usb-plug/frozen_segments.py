#!/usr/bin/env python3
"""Algorithm 1's frozen DMP vectors in training runs, from their episodes.csv.

For each run directory (or episodes.csv) given: every stretch of episodes with the DMP
parameters frozen, the training step it began at, its episodes and successes, its successes in
windows of 10 frozen episodes, the longest run of failures inside it, and the frozen episode at
which a run of 10 failures first completed (where kappa 10 would have released it). The episode
that releases a vector is logged with the flag already cleared, so a vector released by kappa
failures shows a longest run of kappa - 1.

    python3 docs/results/usb-plug/frozen_segments.py runs/usb-admp-ens5k20-s*
"""
import csv
import os
import sys


def segments(path):
    if os.path.isdir(path):
        path = os.path.join(path, "episodes.csv")
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    out, current, start = [], None, None
    for row in rows:
        if row["dmp_frozen"] == "true":
            if current is None:
                current, start = [], int(row["end_step"])
            current.append(row["outcome"] == "success")
        elif current is not None:
            out.append((start, current))
            current = None
    if current is not None:
        out.append((start, current))
    return out


def main():
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    for path in sys.argv[1:]:
        for start, outcomes in segments(path):
            run = longest = 0
            ten_at = None
            for i, success in enumerate(outcomes):
                run = 0 if success else run + 1
                longest = max(longest, run)
                if run >= 10 and ten_at is None:
                    ten_at = i + 1
            windows = [sum(outcomes[i : i + 10]) for i in range(0, min(len(outcomes), 100), 10)]
            print(
                f"{path}: from step {start}: {len(outcomes)} episodes, {sum(outcomes)} successes, "
                f"per 10 {windows}, longest failure run {longest}, "
                f"10 failures in a row at frozen episode {ten_at or '-'}"
            )


if __name__ == "__main__":
    main()
