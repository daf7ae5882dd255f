"""Agent benchmarks: `python -m agents.bench` prints and writes the "agents" block of docs/benchmarks.md.

Starts a simulated robot agent and camera agent as separate processes on loopback (as the demo
does) and measures, from a client process: the round trip of a status query and of a capture
(median, p99); the joint-state stream while the robot agent is idle, while it plans requests
back to back (in its planning process) and while it executes (the world simulation then runs in
its own process): the rate, the largest gap between the publisher's own stamps, the deadlines
it missed by its own count, and the largest gap between arrivals at two subscriber processes (one
of the normal scheduler, one real-time); the time from an execute request to the first motion;
and the rosbag2 (MCAP) write throughput of the recorder's writer. Beside each joint-state window,
as its floor, a bare 500 Hz SCHED_FIFO sleep loop in a process of its own (the OS's and the
virtual machine host's wake-up latency at that moment: on this machine the host stalls one
virtual CPU for ~6 ms about once a second, so a floor measured at another time says little about
a window). The joint-state windows run twice, with the robot agent's threads on
SCHED_FIFO and on the normal scheduler, at the same machine load, which the block reports
(1-minute load average before and after).
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import tempfile
import threading
import time
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np

from agents.devices.realtime import Deadlines, make_current_thread_realtime, make_process_threads_realtime
from agents.sim_cell import start_sim_cell
from agents.transport import messages as m
from agents.transport.client import CelebiClient
from agents.transport.errors import RequestRefusedError
from agents.transport.zenoh_config import ZenohSettings, open_session
from celebi.geometry import Pose, Waypoint, WaypointPath
from celebi.perception import default_grid
from celebi.report import update_benchmarks_doc

PREFIX = "celebi/bench"
GAP_MS = 4.0  # two periods of the default 500 Hz
FLOOR_PRIORITY = 10  # the bare loop's, as the robot agent's default realtime_priority
# Through the container's back wall: planned in full, then refused by the safety guard (the tests'
# unsafe request; here it loads the planning process without moving the robot).
UNSAFE_PATH = WaypointPath(
    "waypoints",
    (
        Waypoint(Pose((0.05, 0.06, 0.08)), "start"),
        Waypoint(Pose((0.05, 0.06, 0.02)), "down"),
        Waypoint(Pose((0.235, 0.06, 0.02)), "into the wall"),
    ),
    0.1,
    1.0,
    0.01,
)


def _pct(values, q) -> float:
    return float(np.percentile(np.asarray(values), q))


def round_trips(fn, n: int) -> list[float]:
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def _stream_stats(recv: list[float], raw: list[bytes]) -> dict[str, float]:
    recv_s = np.array(recv)
    sent = np.array([m.stamp_s(m.deserialize(r, m.T.JOINT_STATE).header.stamp) for r in raw])
    gaps, own = np.diff(recv_s) * 1e3, np.diff(sent) * 1e3
    return {
        "rate_hz": (len(recv_s) - 1) / (recv_s[-1] - recv_s[0]),
        "max_gap_ms": float(gaps.max()),
        "gaps_over": int(np.sum(gaps > GAP_MS)),
        "publisher_max_gap_ms": float(own.max()),
        "publisher_gaps_over": int(np.sum(own > GAP_MS)),
        "n": len(recv_s),
    }


def _probe(conn: Connection, settings: ZenohSettings, key: str, realtime: bool) -> None:
    """A subscriber process and nothing else (so its arrival times are Zenoh's and the OS's, not the
    bench's): records arrival times and payloads between "start" and "stop", then sends statistics.
    ``realtime``: all its threads (Zenoh's receiving ones too) SCHED_FIFO, to see past the OS."""
    recv: list[float] = []
    raw: list[bytes] = []
    on = threading.Event()

    def store(sample) -> None:
        if on.is_set():
            recv.append(time.perf_counter())
            raw.append(sample.payload.to_bytes())

    session = open_session(settings)
    try:
        sub = session.declare_subscriber(key, store)
        if realtime:
            make_process_threads_realtime(10)
        conn.send("ready")
        while (command := conn.recv()) != "close":
            if command == "start":
                recv.clear()
                raw.clear()
                on.set()
            else:
                on.clear()
                conn.send(_stream_stats(recv, raw))
        sub.undeclare()
    finally:
        session.close()


def _floor(conn: Connection, priority: int, period_s: float) -> None:
    """A bare loop on the joint states' deadlines in a process of its own and nothing else, SCHED_FIFO
    at the publisher's priority, between "start" and "stop": what the OS (and a virtual machine's
    host) alone gives a real-time thread on this machine at that moment."""
    realtime = make_current_thread_realtime(priority)
    conn.send("ready")
    while conn.recv() != "close":  # "start"
        clock = Deadlines(period_s)
        while not conn.poll():
            clock.wait()
        assert conn.recv() == "stop"
        conn.send({"realtime": realtime, "cycles": clock.cycles, "missed": clock.missed,
                   "max_late_ms": 1e3 * clock.max_late_s})


class JointStateProbes:
    """Joint-state subscribers in processes of their own, a normal one and a real-time one, and the
    bare loop beside them (the floor)."""

    def __init__(self, settings: ZenohSettings, key: str, priority: int = FLOOR_PRIORITY):
        ctx = multiprocessing.get_context("spawn")
        self._conns, self._procs = {}, []
        for name in ("normal", "realtime", "floor"):
            self._conns[name], child = ctx.Pipe()
            if name == "floor":
                target, args = _floor, (child, priority, 0.002)
            else:
                target, args = _probe, (child, settings, key, name == "realtime")
            proc = ctx.Process(target=target, args=args, daemon=True)
            proc.start()
            self._procs.append(proc)
        for conn in self._conns.values():
            assert conn.recv() == "ready"

    def window(self, client: CelebiClient, seconds: float, during=None) -> dict:
        """``seconds`` of joint states at both subscribers and of the bare loop, the publisher's own
        count of missed deadlines meanwhile; ``during`` (a callable taking the end time) runs meanwhile."""
        before = client.robot_status()
        for conn in self._conns.values():
            conn.send("start")
        t_end = time.perf_counter() + seconds
        if during is not None:
            during(t_end)
        time.sleep(max(0.0, t_end - time.perf_counter()))
        for conn in self._conns.values():
            conn.send("stop")
        out = {name: conn.recv() for name, conn in self._conns.items()}
        after = client.robot_status()
        out["missed"] = after.joint_states_missed - before.joint_states_missed
        out["max_late_ms"] = 1e3 * after.joint_states_max_late_s
        return out

    def close(self) -> None:
        for conn in self._conns.values():
            conn.send("close")
        for proc in self._procs:
            proc.join(timeout=10)


def bag_throughput(folder: Path) -> dict[str, float]:
    """Writes per second of the recorder's writer: joint states and capture-sized point clouds."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    js = m.joint_state_template([f"j{k}" for k in range(6)]).encode(time.time(), position=np.zeros(6),
                                                                    velocity=np.zeros(6))
    cloud = m.serialize(m.point_cloud(np.random.default_rng(0).random((19200, 3)), "camera"))
    out = {}
    for name, data, n in (("joint_states", js, 20000), ("point_clouds", cloud, 200)):
        path = folder / f"bag-{name}"
        with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
            conn = w.add_connection(
                "/x",
                m.T.JOINT_STATE if name == "joint_states" else m.T.POINT_CLOUD2,
                typestore=m.typestore(),
            )
            t0 = time.perf_counter()
            for k in range(n):
                w.write(conn, k, data)
        dt = time.perf_counter() - t0
        out[name] = {"msgs_per_s": n / dt, "mb_per_s": n * len(data) / dt / 1e6, "bytes": len(data)}
    return out


def realtime_threads(pid: int) -> int:
    """How many threads of process ``pid`` run SCHED_FIFO (policy field of /proc/<pid>/task/*/stat)."""
    count = 0
    for stat in Path(f"/proc/{pid}/task").glob("*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        count += fields[38] == str(os.SCHED_FIFO)  # field 41 of stat(5), counted after the name
    return count


def _plan_unsafe_requests(client: CelebiClient):
    def run(t_end: float) -> None:
        def loop() -> None:
            while time.perf_counter() < t_end - 0.5:
                try:
                    client.submit(client.request(path=UNSAFE_PATH))
                except RequestRefusedError:
                    pass
                planned[0] += 1

        t = threading.Thread(target=loop)
        t.start()
        threads.append(t)

    planned, threads = [0], []
    return run, planned, threads


def measure_cell(folder: Path, realtime_priority: int, window_s: float, n_status: int, n_capture: int):
    """One robot agent and one camera agent; the figures of one scheduling policy."""
    extra = f"realtime_priority = {realtime_priority}\n"
    out: dict = {"realtime_priority": realtime_priority}
    with start_sim_cell(folder, PREFIX, robot_extra=extra) as cell, cell.client() as client:
        client.capture(default_grid())  # warm: the world answers once it is up
        out["realtime_threads"] = realtime_threads(cell.procs["robot"].pid)
        if n_status:
            out["status_s"] = round_trips(client.robot_status, n_status)
            out["capture_s"] = round_trips(lambda: client.capture(default_grid()), n_capture)
        probes = JointStateProbes(cell.settings, client.keys("robot/joint_states"))
        try:
            out["idle"] = probes.window(client, window_s)
            during, planned, threads = _plan_unsafe_requests(client)
            out["planning"] = probes.window(client, window_s, during)
            for t in threads:
                t.join()
            out["planned_requests"] = planned[0]
            delays = []
            for k in range(3):
                theta = [0.0, -0.5, 0.0, 0.0, 0.0] if k % 2 == 0 else [0.0, -0.2, -0.5, 0.0, 0.0]
                req = client.request("excavate", theta)
                if k == 0:
                    client.submit(req)
                    out["moving"] = probes.window(client, min(window_s, 4.0))
                    result = client.wait_result(req.request_id, 60)
                else:
                    _, result = client.execute(req)
                delays.append(result.first_motion_delay_s)
            out["first_motion_s"] = delays
        finally:
            probes.close()
    return out


def run(n_status: int = 1000, n_capture: int = 10, window_s: float = 5.0) -> dict:
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="celebi-bench-") as tmp:
        folder = Path(tmp)
        rt = measure_cell(folder / "rt", 10, window_s, n_status, n_capture)
        normal = measure_cell(folder / "normal", 0, window_s, 0, 0)
        bag = bag_throughput(folder)
    return {"load": (load_before, os.getloadavg()[0]), "cpus": os.cpu_count(), "rt": rt,
            "normal": normal, "bag": bag}


def _stream_row(name: str, w: dict) -> str:
    n, rt, f = w["normal"], w["realtime"], w["floor"]
    return (
        f"| joint states {name} | {n['rate_hz']:.1f} Hz, {n['publisher_max_gap_ms']:.1f} ms, "
        f"{w['missed']}, {n['max_gap_ms']:.1f} / {rt['max_gap_ms']:.1f} ms, "
        f"{n['publisher_gaps_over']} / {n['gaps_over']} / {rt['gaps_over']} of {n['n']}; "
        f"bare loop beside it: {f['max_late_ms']:.1f} ms, {f['missed']} | 500 Hz, no gaps |"
    )


def markdown(r: dict) -> str:
    rt, normal = r["rt"], r["normal"]
    st, cap = rt["status_s"], rt["capture_s"]
    rows = [
        "## Agents (Zenoh on loopback, simulated robot and camera as separate processes)",
        "",
        "`python -m agents.bench` (`--no-doc` to only print). Client, robot agent (with its planning",
        f"process), camera agent and the simulated world are separate processes on this {r['cpus']}-core",
        "machine, Zenoh peers on 127.0.0.1. **Machine load** (1-minute load average, other users' jobs",
        f"in their own autogroups): {r['load'][0]:.1f} at the start, {r['load'][1]:.1f} at the end.",
        f"Joint-state streams twice: the robot agent's 500 Hz threads on SCHED_FIFO ({rt['realtime_threads']}"
        f" threads real-time) and on the normal scheduler ({normal['realtime_threads']}).",
        "",
        "Joint-state rows: the rate at a subscriber; the largest gap between the publisher's own stamps;",
        "the deadlines the publisher missed by its own count (`RobotStatus.joint_states_missed`: it was",
        "more than a period late, so it skipped them); the largest gap between arrivals at a subscriber",
        "process of the normal scheduler / one whose threads (Zenoh's receiving ones too) run SCHED_FIFO;",
        f"the number of gaps over {GAP_MS:.0f} ms at the publisher / the normal / the real-time subscriber;",
        "then the floor, measured in the same window: a bare 500 Hz loop in a process of its own that does",
        f"nothing else, SCHED_FIFO at priority {FLOOR_PRIORITY}, one thread — its largest lateness and its",
        "missed deadlines. That is what the OS and the virtual machine's host alone give one real-time",
        "thread here at that moment; a publisher gap of g ms is a lateness of about g − 2 ms.",
        "",
        "| quantity | value | target |",
        "|---|---|---|",
        f"| status round trip, median / p99 ({len(st)} queries) | {1e3 * _pct(st, 50):.2f} / "
        f"{1e3 * _pct(st, 99):.2f} ms | p99 < 5 ms |",
        f"| capture round trip (cloud + height map), median / p99 ({len(cap)}) | {1e3 * _pct(cap, 50):.0f} / "
        f"{1e3 * _pct(cap, 99):.0f} ms | |",
    ]
    for label, cell in (("SCHED_FIFO", rt), ("normal scheduler", normal)):
        rows.append(_stream_row(f"idle ({label})", cell["idle"]))
        planning = f"while planning {cell['planned_requests']} requests ({label})"
        rows.append(_stream_row(planning, cell["planning"]))
        rows.append(_stream_row(f"while executing, world simulating ({label})", cell["moving"]))
    for label, cell in (("SCHED_FIFO", rt), ("normal scheduler", normal)):
        fm = cell["first_motion_s"]
        rows.append(
            f"| execute request → first motion (plan + safety + start), 3 excavations ({label}) | "
            f"{', '.join(f'{1e3 * d:.0f}' for d in fm)} ms | |"
        )
    for name, b in r["bag"].items():
        rows.append(
            f"| bag write ({name.replace('_', ' ')}, {b['bytes']} B each) | {b['msgs_per_s']:.0f} msg/s, "
            f"{b['mb_per_s']:.1f} MB/s | ≥ 500 msg/s for joint states |"
        )
    return "\n".join(rows) + "\n"


def main(argv: list[str] | None = None) -> None:
    # --- Command line argument parsing ---
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-doc", action="store_true", help="print only; leave docs/benchmarks.md alone")
    parser.add_argument("--status-queries", type=int, default=1000)
    parser.add_argument("--window-s", type=float, default=5.0, help="length of each joint-state window")
    args = parser.parse_args(argv)
    text = markdown(run(n_status=args.status_queries, window_s=args.window_s))
    print(text)
    if not args.no_doc:
        print(f"wrote {update_benchmarks_doc('agents', text)}")


if __name__ == "__main__":
    main()
