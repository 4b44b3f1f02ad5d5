"""ur_rtde 1.6.5 (PyPI) against ur-emulator: run by sim/tests/emulator_ur_rtde.rs.

usage: test_ur_rtde.py HOST X,Y,Z,RX,RY,RZ
  HOST: the emulator's address (standard ports 29999/30003/30004, which ur_rtde hard-codes)
  the pose: the emulator's start TCP pose (the simulator's first start draw for task and seed)

Prints `receive_rate <packages/s>` and `servo_error_mm <mm>`; exits non-zero on a failure.
"""

import math
import os
import socket
import sys
import tempfile
import time

import dashboard_client
import rtde_control
import rtde_receive


def fail(msg):
    print(f"FAIL: {msg}", flush=True)
    sys.exit(1)


def main():
    host = sys.argv[1]
    expected = [float(x) for x in sys.argv[2].split(",")]

    # --- RTDEReceiveInterface: rate and values -------------------------------------------
    r = rtde_receive.RTDEReceiveInterface(host)
    if not r.isConnected():
        fail("RTDEReceiveInterface did not connect")
    time.sleep(0.1)
    pose = r.getActualTCPPose()
    err = max(abs(a - b) for a, b in zip(pose, expected))
    if err > 1e-9:
        fail(f"actual_TCP_pose {pose} differs from the start pose {expected} by {err}")
    if r.getRobotMode() != 7:
        fail(f"robot mode {r.getRobotMode()} (expected 7, running)")
    if r.getSafetyMode() != 1:
        fail(f"safety mode {r.getSafetyMode()} (expected 1, normal)")

    # Packages received over 2 s. ur_rtde decodes the TCP stream in order and every package is
    # one 2 ms controller tick (the Rust stream test checks that none is skipped), so the advance
    # of the received `timestamp` counts the packages that reached ur_rtde. ur_rtde's recorder
    # writes one CSV row per receive-callback pass, not per package: packages that arrive
    # together (its thread woken late on a loaded machine) give one row with the latest values,
    # so the row count is a lower bound. It must still show a per-tick stream: many rows one 2 ms
    # tick apart (a controller sending every other tick would show none). Not most: with two
    # training runs loading this 2-core VM, 409 of 962 rows were.
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "rtde.csv")
        ts0 = r.getTimestamp()
        t0 = time.monotonic()
        if not r.startFileRecording(path, ["timestamp"]):
            fail("startFileRecording failed")
        time.sleep(2.0)
        ts1 = r.getTimestamp()
        elapsed = time.monotonic() - t0
        r.stopFileRecording()
        with open(path) as f:
            rows = [line.strip() for line in f if line.strip()]
    stamps = []
    for row in rows[1:]:  # header first
        try:
            stamps.append(float(row.split(",")[0]))
        except ValueError:
            fail(f"unexpected recorder row {row!r}")
    rate = (ts1 - ts0) / 0.002 / elapsed
    recorded = len(stamps) / elapsed
    steps = [b - a for a, b in zip(stamps, stamps[1:])]
    consecutive = sum(1 for d in steps if abs(d - 0.002) < 1e-6)
    print(f"receive_rate {rate:.1f} packages/s (timestamp advanced {ts1 - ts0:.3f} s in "
          f"{elapsed:.3f} s); recorder {recorded:.1f} rows/s, {consecutive}/{len(steps)} "
          f"steps of 2 ms", flush=True)
    if rate < 480.0:
        fail(f"RTDEReceiveInterface received {rate:.1f} packages/s, below 480")
    if recorded < 300.0 or consecutive < 0.2 * len(steps):
        fail("the recorder does not show a per-tick 500 Hz stream")

    # --- RTDEControlInterface: servoL at 500 Hz for 2 s ----------------------------------
    c = rtde_control.RTDEControlInterface(host)
    start = r.getActualTCPPose()
    target = list(start)
    target[1] += 0.005
    target[2] += 0.02
    dt = 1.0 / 500.0
    for _ in range(1000):
        t_start = c.initPeriod()
        if not c.servoL(target, 0.5, 0.5, dt, 0.1, 300):
            fail("servoL returned false")
        c.waitPeriod(t_start)
    reached = r.getActualTCPPose()
    c.servoStop()
    c.stopScript()
    c.disconnect()
    error_mm = 1e3 * math.sqrt(sum((a - b) ** 2 for a, b in zip(reached[:3], target[:3])))
    print(f"servo_error_mm {error_mm:.4f}", flush=True)
    if error_mm > 1.0:
        fail(f"servoL left the TCP at {reached}, {error_mm:.3f} mm from {target}")

    # --- DashboardClient (checks the reply strings) and the protective-stop hook ---------
    d = dashboard_client.DashboardClient(host)
    d.connect()
    d.powerOn()
    d.brakeRelease()
    if not d.isInRemoteControl():
        fail("isInRemoteControl() is false")
    print(f"dashboard: {d.polyscopeVersion()}, serial {d.getSerialNumber()}, {d.robotmode()}",
          flush=True)
    with socket.create_connection((host, 29999), timeout=3) as s:
        s.recv(1024)  # greeting
        s.sendall(b"emulator protective stop\n")
        reply = s.recv(1024).decode().strip()
        if reply != "Protective stop triggered":
            fail(f"protective-stop hook replied {reply!r}")
    if not wait_for(r.isProtectiveStopped):
        fail("isProtectiveStopped() did not become true")
    if r.getSafetyMode() != 3 or not (r.getSafetyStatusBits() & (1 << 2)):
        fail(f"safety mode {r.getSafetyMode()}, bits {r.getSafetyStatusBits():#x} in a protective stop")
    d.unlockProtectiveStop()  # raises on an unexpected reply
    d.closeSafetyPopup()
    if not wait_for(lambda: not r.isProtectiveStopped()):
        fail("protective stop still set after unlockProtectiveStop()")
    d.disconnect()
    r.disconnect()
    print("OK", flush=True)


def wait_for(predicate, timeout=1.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if predicate():
            return True
        time.sleep(0.005)
    return False


if __name__ == "__main__":
    main()
