#!/usr/bin/env python3
"""Runs every benchmark of the project and writes docs/BENCHMARKS.md (`make bench`).

The Makefile builds the release binaries and examples first and runs this with its environment
(CARGO_TARGET_DIR, the torch venv first on PATH). Each benchmark's printed table is captured as
it is; the document gets the machine, the date, the commit, and one section per benchmark. It is
written atomically (temp file + rename), and only when every benchmark succeeded: otherwise the
partial document and the logs stay in the log directory and the exit status is 1.

Environment:
  BENCH_QUICK=1         shorter runs for a smoke check (not representative), no training run
  BENCH_TRAIN_STEPS=N   steps of the A2 training run (default 40000; quick 0; 0 skips it)
  BENCH_OUT=path        output document (default docs/BENCHMARKS.md)
  BENCH_LOG_DIR=dir     stderr of each benchmark (default $CARGO_TARGET_DIR/bench-logs/<time>)
"""

import csv
import datetime
import json
import os
import platform
import shlex
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
QUICK = os.environ.get("BENCH_QUICK", "") not in ("", "0")
TARGET = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
RELEASE = TARGET / "release"
LEARNER = str(RELEASE / "learner")
CONTROLLER_BENCH = str(RELEASE / "examples" / "bench")
# The convergence criterion of DESIGN.md and learner::insertion::metrics.
CONVERGENCE_WINDOW = 20
CONVERGENCE_SUCCESSES = 18


def pick(full, quick):
    return quick if QUICK else full


@dataclass
class Bench:
    title: str
    what: str
    argv: list
    # "markdown": the output holds Markdown tables; "text": shown in a code block.
    output: str = "markdown"
    timeout_s: int = 900
    stdout: str = ""
    seconds: float = 0.0
    error: str = ""
    extra: list = field(default_factory=list)


def benches(train_steps, train_dir):
    b = [
        Bench(
            "RTDE data-package decode",
            "Framing + message + value decode of one 500 Hz output package of the controller's "
            "recipe (target < 1 us).",
            ["cargo", "bench", "-p", "shared", "--bench", "rtde_decode"],
        ),
        Bench(
            "Controller tick",
            "Compute time of one 2 ms tick (law + supervisor + bookkeeping) over replayed "
            "states; peers: the first-order servo double and the simulator backend (target "
            "p99.9 < 5 us for law + supervisor).",
            [CONTROLLER_BENCH, "tick", "--ticks", pick("1000000", "100000")],
        ),
        Bench(
            "IPC round trip",
            "Action -> observation between two processes over iceoryx2, event-driven and "
            "busy-poll (target p99 < 50 us event-driven).",
            [CONTROLLER_BENCH, "ipc", "--rounds", pick("20000", "2000")],
        ),
        Bench(
            "Lockstep throughput",
            "RL steps per second through the controller-rt daemon (simulator backend, lockstep) "
            "against Controller::step_action in-process.",
            [CONTROLLER_BENCH, "lockstep", "--steps", pick("2000", "200")],
        ),
        Bench(
            "500 Hz loop wake-up lateness",
            "Lateness of the absolute-deadline loop at SCHED_OTHER and SCHED_FIFO 80 (the FIFO "
            "row needs root or LimitRTPRIO).",
            [CONTROLLER_BENCH, "lateness", "--seconds", pick("30", "2")],
            timeout_s=300,
        ),
        Bench(
            "UR3e backend on loopback",
            "controller-rt's ur3e backend against ur-emulator in the same process: RTDE package "
            "arrival to command sent, and package decode.",
            [str(RELEASE / "examples" / "ur3e_bench"), "--seconds", pick("30", "3")],
        ),
        Bench(
            "Simulator real-time factor",
            "Cost of one 2 ms simulator tick (servo model, compliant wrist, rapier step) along "
            "the scripted expert's demonstrations, free space and in contact.",
            [str(RELEASE / "sim-bench"), "--runs", pick("5", "1")] + pick([], ["l-a1"]),
            output="text",
        ),
        Bench(
            "SAC update vs Stable-Baselines3",
            "One SAC gradient update (batch 256, 2 x 256 MLPs, obs 40, act 26) of learner "
            "(tch) and of Stable-Baselines3 2.9.2 in the same run, CPU, 2 threads.",
            [LEARNER, "sac", "bench", "--obs", "40", "--act", "26", "--threads", "2",
             "--cpu", "--sb3", "--updates", pick("1000", "100")],
        ),
        Bench(
            "DMP fit and rollout",
            "Fit of one 6-DoF Cartesian DMP (50 basis functions) and a 1,000-step rollout.",
            [LEARNER, "traj", "bench", "--iterations", pick("200", "20")],
        ),
        Bench(
            "HGCIL skill policy",
            "Training on 6 demonstrations, fine-tuning, and one inference of the 3 x 256 skill "
            "policy, 1 libtorch thread.",
            [LEARNER, "skill", "bench", "--threads", "1"],
        ),
    ]
    if train_steps > 0:
        b.append(
            Bench(
                "A2 training run",
                f"One full `learner train` of l-a2 with ADMP, seed 0, {train_steps} RL steps, "
                "1 libtorch thread, into a temporary run directory.",
                [LEARNER, "train", "--task", "l-a2", "--method", "admp", "--seed", "0",
                 "--steps", str(train_steps), "--threads", "1", "--quiet",
                 "--out", str(train_dir)],
                timeout_s=4 * 3600,
            )
        )
    return b


def read(path):
    try:
        return Path(path).read_text()
    except OSError:
        return ""


def run(cmd, timeout=30):
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=REPO,
                             env={**os.environ, "GIT_OPTIONAL_LOCKS": "0"})
        return out.stdout.strip() if out.returncode == 0 else ""
    except (OSError, subprocess.TimeoutExpired):
        return ""


def machine():
    cpuinfo = read("/proc/cpuinfo")
    model = next((line.split(":", 1)[1].strip() for line in cpuinfo.splitlines()
                  if line.startswith("model name")), platform.processor() or "unknown")
    cores = set()
    phys = core = None
    for line in cpuinfo.splitlines() + [""]:
        if line.startswith("physical id"):
            phys = line.split(":", 1)[1].strip()
        elif line.startswith("core id"):
            core = line.split(":", 1)[1].strip()
        elif not line.strip():
            if core is not None:
                cores.add((phys, core))
            phys = core = None
    meminfo = {line.split(":")[0]: line.split(":")[1].strip() for line in
               read("/proc/meminfo").splitlines() if ":" in line}
    mem_kib = int(meminfo.get("MemTotal", "0 kB").split()[0])
    uname = platform.uname()
    os_name = next((line.split("=", 1)[1].strip('"') for line in
                    read("/etc/os-release").splitlines() if line.startswith("PRETTY_NAME=")),
                   uname.system)
    governor = read("/sys/devices/system/cpu/cpu0/cpufreq/scaling_governor").strip()
    rt = read("/sys/kernel/realtime").strip() == "1" or "PREEMPT_RT" in uname.version
    virt = run(["systemd-detect-virt"]) or "none detected"
    py = "import torch, stable_baselines3 as s; print(torch.__version__, s.__version__)"
    versions = run(["python3", "-c", py], timeout=120).split()
    rows = [
        ("CPU", model),
        ("cores", f"{os.cpu_count()} logical, {len(cores) or '?'} physical"),
        ("memory", f"{mem_kib / 1024 / 1024:.1f} GiB"),
        ("kernel", f"{uname.release} ({uname.version}){', PREEMPT_RT' if rt else ''}"),
        ("OS", os_name),
        ("virtualisation", virt),
        ("CPU governor", governor or "not exposed"),
        ("user", "root (SCHED_FIFO and mlockall permitted)" if os.geteuid() == 0
         else "not root (SCHED_FIFO rows need LimitRTPRIO)"),
        ("rustc", run(["rustc", "-V"]) or "?"),
        ("PyTorch / Stable-Baselines3", " / ".join(versions) if versions else "?"),
    ]
    return rows


def commit():
    head = run(["git", "rev-parse", "HEAD"])
    if not head:
        return "unknown (not a git checkout)"
    dirty = subprocess.run(["git", "diff", "--quiet", "HEAD", "--"], cwd=REPO,
                           env={**os.environ, "GIT_OPTIONAL_LOCKS": "0"},
                           capture_output=True).returncode != 0
    return head + (" with uncommitted changes" if dirty else "")


def loadavg():
    return " ".join(read("/proc/loadavg").split()[:3])


def spaced_tables(text):
    """Blank lines around each block of table rows, so Markdown renders them as tables."""
    out, in_table = [], False
    for line in text.splitlines():
        is_row = line.lstrip().startswith("|")
        if is_row != in_table and out and out[-1] != "":
            out.append("")
        out.append(line.rstrip())
        in_table = is_row
    return "\n".join(out).strip()


def training_results(train_dir):
    """Final success rate and steps to converge from episodes.csv, speed from summary.json."""
    rows = list(csv.DictReader(open(train_dir / "episodes.csv", newline="")))
    summary = json.loads((train_dir / "summary.json").read_text())
    success = [r["outcome"] == "success" for r in rows]
    converged = None
    for i in range(CONVERGENCE_WINDOW - 1, len(rows)):
        if sum(success[i - CONVERGENCE_WINDOW + 1:i + 1]) >= CONVERGENCE_SUCCESSES:
            converged = int(rows[i]["end_step"])
            break
    tail = success[-CONVERGENCE_WINDOW:]
    collisions = sum(r["outcome"] == "collision" for r in rows)
    lines = [
        "| measurement | value |",
        "| --- | --- |",
        f"| RL steps | {summary['steps']} |",
        f"| episodes | {len(rows)} |",
        f"| training wall-clock | {summary['train_seconds']:.0f} s |",
        f"| RL steps/s | {summary['steps_per_second']:.1f} "
        f"({summary['steps_per_second'] * 0.05:.1f}x real time at 20 Hz) |",
        f"| success rate, last {len(tail)} episodes | "
        f"{100 * sum(tail) / max(len(tail), 1):.0f}% |",
        f"| collision percentage (all episodes) | {100 * collisions / max(len(rows), 1):.1f}% |",
        "| steps to converge (18 of the last 20 episodes succeed) | "
        f"{converged if converged is not None else 'not reached'} |",
    ]
    return "\n".join(lines)


def main():
    train_steps = int(os.environ.get("BENCH_TRAIN_STEPS", pick("40000", "0")))
    out_path = Path(os.environ.get("BENCH_OUT", REPO / "docs" / "BENCHMARKS.md"))
    stamp = datetime.datetime.now(datetime.timezone.utc)
    log_dir = Path(os.environ.get("BENCH_LOG_DIR",
                                  TARGET / "bench-logs" / stamp.strftime("%Y%m%dT%H%M%SZ")))
    log_dir.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="bench-", dir=log_dir))
    train_dir = work / "l-a2-admp-s0"

    header = [
        "# Benchmarks",
        "",
        "Written by `make bench` (tests/bench/bench.py); every number below comes from one run of "
        "the commands shown, on the machine described here. Re-run `make bench` to refresh it.",
        "",
    ]
    if QUICK:
        header += ["**Quick mode (`BENCH_QUICK=1`): shortened runs for a smoke check; these "
                   "numbers are not representative.**", ""]
    header += ["| | |", "| --- | --- |",
               f"| date | {stamp.strftime('%Y-%m-%d %H:%M UTC')} |",
               f"| commit | {commit()} |"]
    header += [f"| {k} | {v} |" for k, v in machine()]
    header.append(f"| load average at start | {loadavg()} |")

    todo = benches(train_steps, train_dir)
    sections, failed = [], []
    for i, b in enumerate(todo, 1):
        cmd_text = " ".join(shlex.quote(a) for a in b.argv).replace(str(TARGET), "$CARGO_TARGET_DIR")
        print(f"bench: [{i}/{len(todo)}] {b.title}: {cmd_text}", file=sys.stderr, flush=True)
        log = log_dir / f"{i:02d}-{b.title.lower().replace(' ', '-').replace('/', '-')}.log"
        t0 = time.monotonic()
        try:
            with open(log, "w") as err:
                p = subprocess.run(b.argv, cwd=REPO, stdout=subprocess.PIPE, stderr=err,
                                   text=True, timeout=b.timeout_s)
            b.stdout = p.stdout
            if p.returncode != 0:
                b.error = f"exit status {p.returncode}"
        except subprocess.TimeoutExpired:
            b.error = f"timed out after {b.timeout_s} s"
        except OSError as e:
            b.error = f"could not start: {e}"
        b.seconds = time.monotonic() - t0
        body = ""
        if not b.error and b.title == "A2 training run":
            try:
                body = training_results(train_dir) + "\n\nThe run's own summary line:\n\n```text\n" \
                    + b.stdout.strip() + "\n```"
            except (OSError, KeyError, ValueError) as e:
                b.error = f"reading the run directory {train_dir}: {e}"
        elif not b.error:
            body = spaced_tables(b.stdout) if b.output == "markdown" \
                else "```text\n" + b.stdout.rstrip() + "\n```"
        if b.error:
            failed.append(b.title)
            tail = read(log)[-3000:]
            body = f"**Failed: {b.error}.** Last lines of its stderr ({log}):\n\n```text\n{tail}\n```"
            print(f"bench: {b.title} FAILED: {b.error} (log {log})", file=sys.stderr, flush=True)
        sections += [f"## {i}. {b.title}", "", b.what, "", f"`{cmd_text}` ({b.seconds:.0f} s)",
                     "", body, ""]

    if train_steps <= 0:
        sections += ["## A2 training run", "",
                     "Skipped (quick mode or `BENCH_TRAIN_STEPS=0`).", ""]
    header += [f"| load average at end | {loadavg()} |", ""]
    text = "\n".join(header + sections).rstrip() + "\n"

    target = out_path if not failed else log_dir / "BENCHMARKS.partial.md"
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".BENCHMARKS.", suffix=".tmp", dir=target.parent)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(tmp, 0o644)
    os.replace(tmp, target)
    if failed:
        print(f"bench: {len(failed)} failed ({', '.join(failed)}); {out_path} left as it was; "
              f"partial report {target}", file=sys.stderr)
        return 1
    print(f"bench: wrote {target}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
