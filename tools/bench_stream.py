#!/usr/bin/env python3
"""Streaming benchmark on real SocketCAN: every figure from this one run.

    .venv/bin/python tools/bench_stream.py [--quick] [--repeat N] [--protocol P|all]

Runs itself inside tools/vcan-run when this machine has no vcan0.  For the
paper profile (5 s, both axes) at 1 and 2 kHz: the streamer (`hopper-fw
stream`, absolute deadlines) against two simulated drivers, with `candump`
recording the psi setpoints with the kernel's receive time; and, in the
same run, a plain `time.sleep(period)` loop sending the same frames.
Reports frames lost, total duration error and period error p50/p99/max
of node 1's setpoint frames (hopper 0x101, odrive Set_Input_Vel 0x02D, cia402
RPDO1 0x201, each tick's RPDOs then its SYNC; mit the command to motor 1, 0x001, on
motors with the hip on the output shaft and 0.3 m of leg per turn; moteus the CAN-FD
make_position to controller 1, 0x8001), per protocol;
with --repeat N, N streamer runs per rate and the spread of their p99 (on a
shared machine one run's tail says as much about the neighbours as about
the streamer).
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from hopper_fw.canbus.registry import PROTOCOLS

ROOT = Path(__file__).resolve().parents[1]

CLI = [sys.executable, "-m", "hopper_fw.cli"]
BUS = ["-i", "socketcan", "-c", "vcan0"]
CANDUMP = ["candump", "-L", "-r", str(4 << 20)]  # a 4 MiB socket buffer: it must not drop


SETPOINT_ID = {"hopper": 0x101, "odrive": 0x02D, "cia402": 0x201, "mit": 0x001,
               "moteus": 0x8001}  # fmt: skip
SKIP = {"mit": 3, "moteus": 2}
"""Frames to node 1 before its first setpoint: mit's EXIT, ZERO_POSITION and ENTER;
moteus' query and make_stop."""
"""The frame whose kernel receive times are measured: node 1's setpoint."""
MIT_AXES = {  # the paper's leg on MIT motors: the hip on the output shaft, 0.3 m per turn
    "psi: {node: 1, gear_ratio: 10.0}": "psi: {node: 1, gear_ratio: 1.0}",
    "l:   {node: 2, lead: 0.01}": "l:   {node: 2, lead: 0.3}",
}


def _compile(rate: int, out: Path, protocol: str = "hopper") -> Path:
    prof = out / f"paper_{rate}_{protocol}.yaml"
    text = (ROOT / "profiles/paper_example.yaml").read_text()
    text = text.replace("rate_hz: 1000", f"rate_hz: {rate}")
    text = text.replace("protocol: hopper", f"protocol: {protocol}")
    for before, after in MIT_AXES.items() if protocol == "mit" else ():
        assert before in text, before
        text = text.replace(before, after)
    prof.write_text(text)
    build = out / f"build_{rate}"
    if build.exists():  # one build per rate: the protocol is the profile's bus section
        return prof, build
    subprocess.run(
        CLI
        + [
            "compile",
            str(ROOT / "tests/golden/paper_example.plan.json"),
            "--profile",
            str(prof),
            "-o",
            str(build),
        ],
        check=True,
        stdout=subprocess.DEVNULL,
    )  # stream plays only a verified build
    subprocess.run(CLI + ["verify", str(build)], check=True, stdout=subprocess.DEVNULL)
    return prof, build


def _id_text(cid: int) -> str:
    """As candump writes (and reads) an ID: 8 digits for a 29-bit one."""
    return f"{cid:08X}" if cid > 0x7FF else f"{cid:03X}"


def _candump(log: Path, cid: int = 0x101):
    mask = "1FFFFFFF" if cid > 0x7FF else "7FF"
    return subprocess.Popen(CANDUMP + [f"vcan0,{_id_text(cid)}:{mask}"], stdout=open(log, "w"))


def _stamps(log: Path, cid: int = 0x101) -> np.ndarray:
    out = []
    for line in log.read_text().splitlines():
        if f" {_id_text(cid)}#" in line:
            out.append(float(line.split()[0].strip("()")))
    return np.array(out)


def _figures(stamps: np.ndarray, ticks: int, rate: int) -> dict:
    dt = 1.0 / rate
    err = np.abs(np.diff(stamps) - dt) if len(stamps) > 1 else np.zeros(1)
    return {
        "lost": ticks + 1 - len(stamps),
        "duration_error": (stamps[-1] - stamps[0]) - ticks * dt if len(stamps) else float("nan"),
        "p50": float(np.percentile(err, 50)),
        "p99": float(np.percentile(err, 99)),
        "max": float(err.max()),
    }


def run_streamer(rate: int, tmp: Path, protocol: str = "hopper") -> dict:
    prof, build = _compile(rate, tmp, protocol)
    log = tmp / f"stream_{rate}_{protocol}.log"
    cid = SETPOINT_ID[protocol]
    sims = [
        subprocess.Popen(
            CLI
            + [
                "sim-driver",
                "--protocol",
                protocol,
                "--node",
                str(n),
                *BUS,
                "--rate",
                str(rate),
                "--once",
                "--timeout",
                "60",
                "--watchdog-timeout",
                "1",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        for n in (1, 2)
    ]
    time.sleep(1.0)
    dump = _candump(log, cid)
    time.sleep(0.3)
    res = subprocess.run(
        CLI
        + [
            "stream",
            str(build),
            "--profile",
            str(prof),
            *BUS,
            "--late-abort",
            "500",
            "--max-bus-load",
            "100",  # cia402 at 2 kHz: 92 % of a 1 Mbit/s bus, past the default 70 %
        ],
        capture_output=True,
        text=True,
    )
    for s in sims:
        if res.returncode != 0:  # no stream for the --once drivers to end on
            s.send_signal(signal.SIGINT)
        s.wait(timeout=30)
    time.sleep(0.2)
    dump.send_signal(signal.SIGINT)
    dump.wait()
    ticks = int(5.0 * rate)
    # the stream's N + 1 setpoints (cia402 sends one more RPDO1 after them: the disable;
    # moteus one more make_stop; mit and moteus send others before them, SKIP)
    skip = SKIP.get(protocol, 0)
    fig = _figures(_stamps(log, cid)[skip : skip + ticks + 1], ticks, rate)
    fig["exit"] = res.returncode
    fig["note"] = "" if res.returncode == 0 else res.stderr.strip()
    fig["load"] = [ln for ln in res.stdout.splitlines() if "bus load" in ln]
    return fig


def run_plain_sleep(rate: int, tmp: Path) -> dict:
    """The naive loop: send, then time.sleep(period); no deadlines."""
    import can

    from hopper_fw.canbus import protocol as p

    log = tmp / f"plain_{rate}.log"
    dump = _candump(log)
    time.sleep(0.3)
    bus = can.Bus(interface="socketcan", channel="vcan0")
    ticks = int(5.0 * rate)
    period = 1.0 / rate
    for k in range(ticks + 1):
        bus.send(p.encode_setpoint(1, 0, k, k))
        bus.send(p.encode_setpoint(2, 0, k, k))
        time.sleep(period)
    bus.shutdown()
    time.sleep(0.2)
    dump.send_signal(signal.SIGINT)
    dump.wait()
    return _figures(_stamps(log), ticks, rate)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1 kHz only")
    ap.add_argument(
        "--repeat",
        type=int,
        default=1,
        metavar="N",
        help="stream N times at each rate (the plain loop runs once)",
    )
    ap.add_argument(
        "--protocol",
        choices=(*PROTOCOLS, "all"),
        default="hopper",
        help="the drives' protocol, or each in turn (hopper)",
    )
    args = ap.parse_args()
    if not os.path.exists("/sys/class/net/vcan0"):
        os.execv(
            str(ROOT / "tools/vcan-run"), [str(ROOT / "tools/vcan-run"), sys.executable, *sys.argv]
        )
    # 5 kHz on two axes needs 135 % of a 1 Mbit/s classic CAN bus: the pre-flight refuses
    # it, and --max-bus-load stops at 100 %
    rates = [1000] if args.quick else [1000, 2000]
    protocols = list(PROTOCOLS) if args.protocol == "all" else [args.protocol]
    print("hopper-fw streaming benchmark on vcan0 (candump kernel timestamps, one run)")
    print(f"{'what':<40}{'lost':>6}{'duration err':>15}{'p50':>9}{'p99':>9}{'max':>9}")

    def row(label, f):
        print(
            f"{label:<40}{f['lost']:>6}{f['duration_error'] * 1e3:>12.3f} ms"
            f"{f['p50'] * 1e6:>7.0f}us{f['p99'] * 1e6:>7.0f}us{f['max'] * 1e6:>7.0f}us"
        )

    def met(r):
        return r["lost"] == 0 and abs(r["duration_error"]) <= 1e-3 and r["p99"] <= 100e-6

    with tempfile.TemporaryDirectory(prefix="hopper-bench-") as d:
        tmp = Path(d)
        results = {}
        for rate in rates:
            for protocol in protocols:
                runs = []
                for i in range(args.repeat):
                    runs.append(run_streamer(rate, tmp, protocol))
                    label = f"{protocol}, 2 axes at {rate} Hz" + (
                        f" #{i + 1}" if args.repeat > 1 else ""
                    )
                    row(label, runs[-1])
                    if runs[-1]["exit"]:
                        print(f"   streamer exit {runs[-1]['exit']}: {runs[-1]['note']}")
                if args.repeat > 1:
                    p99 = sorted(r["p99"] * 1e6 for r in runs)
                    print(
                        f"   {protocol} p99 over {len(runs)} runs: median {np.median(p99):.0f}"
                        f" us, range {p99[0]:.0f}-{p99[-1]:.0f} us"
                    )
                results[rate, protocol] = runs
            results[rate, "plain"] = b = run_plain_sleep(rate, tmp)
            row(f"plain time.sleep loop, {rate} Hz", b)
        b = results[1000, "plain"]
        for protocol in protocols:
            runs = results[1000, protocol]
            hits = sum(met(r) for r in runs)
            p99 = float(np.median([r["p99"] for r in runs]))
            dur = float(np.median([abs(r["duration_error"]) for r in runs]))
            print(
                f"{protocol} at 1 kHz: targets (0 lost, |duration error| <= 1 ms, p99 <= 100 us)"
                f" met in {hits} of {len(runs)}; plain-loop / streamer"
                f"{' (median run)' if len(runs) > 1 else ''}: duration error"
                f" {abs(b['duration_error']) / max(dur, 1e-9):.0f}x, p99"
                f" {b['p99'] / max(p99, 1e-9):.2f}x"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
