"""Simulation benchmark: raw MuJoCo stepping against the sim service's loop, and the
lockstep round trip over Zenoh.

    python bench/sim.py [--quick] [--longer-period 0.2]

For each scene, in one run:
- raw against service, in alternating windows on one core: a raw window runs
  ``Scene.step()`` control periods in this process; then the sim service (a process,
  realtime mode, unpaced with ``--speed 0``, publishing robot/state and world/state every
  period to a real router) runs while it is let go (SIGCONT / SIGSTOP), its rate read
  off the sim time of the states it publishes.  Overhead = median raw / median service
  − 1, with the spread of the window pairs;
- the transport floor: what the two puts of a period cost in a loop that does nothing
  else (no physics, no encoding);
- lockstep: a plain Zenoh client puts a command and waits for the state it produces.

The targets are at the default control period; a longer period is measured as well,
to show that the overhead is a fixed cost per published period.

Writes bench/results/sim.json.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import one_core, progress, table, write

CORES = sorted(os.sched_getaffinity(0))
one_core()
CORE = min(os.sched_getaffinity(0))
#: Where this process, its Zenoh threads and the router go while the service is measured,
#: so that they do not steal the service's core.
OTHER = {c for c in CORES if c != CORE} or {CORE}
SERVICE_CORE = None if "--unpinned" in sys.argv else CORE

import numpy as np  # noqa: E402
import zenoh  # noqa: E402

from sensorimotor.messages import decode, encode  # noqa: E402
from sensorimotor.scenes import make_scene  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from sensorimotor.transport.launch import launch  # noqa: E402
from services.sim.main import SimSettings  # noqa: E402
from tests.harness import client_config, free_port  # noqa: E402

#: The sim service's default control period, s: where the targets apply.
DEFAULT_PERIOD = SimSettings().control_period


def raw_window(scene, seconds: float) -> float:
    """Physics steps per second of ``scene.step()`` in this thread, for ``seconds``."""
    periods, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        scene.step()
        periods += 1
    return periods * scene.substeps / (time.perf_counter() - t0)


def start(service: str, *args: str, core: int | None = None) -> subprocess.Popen:
    pre = (lambda: os.sched_setaffinity(0, {core})) if core is not None else None
    return launch(
        service,
        args,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        preexec_fn=pre,
    )


def connect(endpoint: str) -> zenoh.Session:
    for _ in range(100):
        try:
            return zenoh.open(client_config(endpoint))
        except zenoh.ZError:
            time.sleep(0.1)
    raise RuntimeError("router did not start")


def stop(*procs: subprocess.Popen) -> None:
    for p in procs:
        p.send_signal(2)
    for p in procs:
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()


def raw_and_service(
    name: str, period: float, windows: int, seconds: float, endpoint: str, robot: str
):
    """Steps per second of the raw loop and of the service, in alternating windows.

    The service runs unpaced; between its windows it is stopped (SIGSTOP), and a raw
    window runs on the same core.  The machine's speed drifts (it is shared), so each
    pair of windows is measured within a second of each other, and the medians of many
    are compared.  Both loops start from the scene's home state; a scene's per-period
    cost is steady after a few seconds of sim time (see Scene.FLUSH_BELOW).
    """
    scene = make_scene(name, control_period=period)
    dt = scene.model.opt.timestep
    sim = start(
        "sim",
        "--scene",
        name,
        "--control-period",
        str(period),
        "--mode",
        "realtime",
        "--speed",
        "0",
        "--robot",
        robot,
        "--connect",
        endpoint,
        core=SERVICE_CORE,
    )
    states: list[tuple[float, float]] = []
    raw, svc = [], []
    with connect(endpoint) as s:  # its threads are on OTHER, with this thread
        sub = s.declare_subscriber(
            f"sensorimotor/{robot}/robot/state",
            lambda smp: states.append(
                (time.perf_counter(), decode("robot_state", smp.payload.to_bytes()).t)
            ),
        )
        deadline = time.monotonic() + 30
        while len(states) < 20 and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)  # warm up
        for k in range(windows):
            sim.send_signal(signal.SIGSTOP)
            time.sleep(0.05)  # let the last states drain
            os.sched_setaffinity(0, {CORE})
            raw.append(raw_window(scene, seconds))
            os.sched_setaffinity(0, OTHER)
            sim.send_signal(signal.SIGCONT)
            time.sleep(0.05)
            i0 = len(states)
            time.sleep(seconds)
            (w0, t0), (w1, t1) = states[i0], states[-1]
            svc.append((t1 - t0) / dt / (w1 - w0))
            if k % 5 == 4:
                progress(f"{name}: {k + 1}/{windows} window pairs")
        sub.undeclare()
    stop(sim)
    return np.array(raw), np.array(svc)


def transport_floor(name: str, spin: float, count: int, endpoint: str) -> dict:
    """What the two puts of a period cost on their own, on this machine.

    A loop pinned to the service's core spins for ``spin`` seconds (the scene's raw
    physics per period) and then puts two payloads of the sizes the sim sends (robot/state and
    world/state, through a session whose threads share that core, as the service's do);
    against the same loop without the puts, in alternating windows.  No encoding and no
    physics: the part of the overhead that no change to the service's Python removes.
    """
    scene = make_scene(name)
    x = scene.task()
    state = encode(
        "robot_state",
        t=0.0,
        seq=0,
        source="sim",
        scene=name,
        mode="realtime",
        names=list(scene.task_names),
        x=x,
        x_target=x,
        q=scene.joint_positions,
        clipped={"step": False, "workspace": False, "joints": False},
        holding=False,
        tracking_error=0.0,
        commands=0,
        rejected=0,
    )
    world = encode("world_state", t=0.0, seq=0, source="sim", **scene.world_fields())
    payloads = [bytes(len(state)), bytes(len(world))]

    def window(put: bool) -> float:
        n, w0 = 0, time.perf_counter()
        while time.perf_counter() - w0 < 0.1:
            until = time.perf_counter() + spin
            while time.perf_counter() < until:
                pass
            if put:
                pubs[0].put(payloads[0])
                pubs[1].put(payloads[1])
            n += 1
        return (time.perf_counter() - w0) / n

    with connect(endpoint) as reader:  # its threads on OTHER, with this thread
        sub = reader.declare_subscriber("sensorimotor/floor/state", lambda _: None)
        os.sched_setaffinity(0, {CORE})
        with connect(endpoint) as writer:  # its threads on CORE, as the service's are
            pubs = [writer.declare_publisher(f"sensorimotor/floor/{k}") for k in ("state", "world")]
            time.sleep(0.2)
            bare, puts = [], []
            for _ in range(count):
                bare.append(window(False))
                puts.append(window(True))
            for p in pubs:
                p.undeclare()
        os.sched_setaffinity(0, OTHER)
        sub.undeclare()
    per = float(np.median(puts) - np.median(bare))
    return {"physics_us": 1e6 * spin, "two_puts_us": 1e6 * per, "fraction": per / spin}


def lockstep_round_trip(name: str, count: int, endpoint: str, robot: str) -> np.ndarray:
    sim = start(
        "sim",
        "--scene",
        name,
        "--mode",
        "lockstep",
        "--robot",
        robot,
        "--connect",
        endpoint,
        core=SERVICE_CORE,
    )
    seqs = []
    n = make_scene(name).n
    with connect(endpoint) as s:
        sub = s.declare_subscriber(
            f"sensorimotor/{robot}/robot/state",
            lambda smp: seqs.append(decode("robot_state", smp.payload.to_bytes()).seq),
        )
        pub = s.declare_publisher(f"sensorimotor/{robot}/robot/command")
        deadline = time.monotonic() + 30
        while not seqs and time.monotonic() < deadline:
            time.sleep(0.05)
        rtt = []
        rng = np.random.default_rng(0)
        for k in range(count):
            seen = seqs[-1]
            u = 1e-4 * rng.uniform(-1, 1, n)
            t0 = time.perf_counter()
            pub.put(encode("command", t=0.0, seq=k, source="bench", u=u))
            while seqs[-1] == seen:
                time.sleep(0)  # yield: keep the latency of the check itself small
            rtt.append(time.perf_counter() - t0)
        pub.undeclare()
        sub.undeclare()
    stop(sim)
    return 1e3 * np.array(rtt[10:])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument(
        "--unpinned",
        action="store_true",
        help="let the service's Zenoh threads use every core (the physics still "
        "runs on one thread)",
    )
    ap.add_argument(
        "--longer-period",
        type=float,
        default=0.2,
        help="also measure the overhead at this control period, s (0: skip)",
    )
    a = ap.parse_args()
    windows, seconds = (6, 0.3) if a.quick else (20, 0.4)
    count = 100 if a.quick else 500
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = start("router", "--listen", endpoint, core=min(OTHER))
    rows, results, longer = [], {}, {}
    # The targets are at the default control period; the longer one shows how the
    # overhead, a fixed cost per published period, shrinks as each period holds more
    # physics.
    runs = [(n, DEFAULT_PERIOD) for n in ("beam", "ultrasound")]
    if a.longer_period:
        runs += [(n, a.longer_period) for n in ("beam", "ultrasound")]
    try:
        for name, period in runs:
            scene = make_scene(name, control_period=period)
            dt = scene.model.opt.timestep
            os.sched_setaffinity(0, OTHER)
            robot = f"bench{name}{round(1000 * period)}"
            raws, svcs = raw_and_service(name, period, windows, seconds, endpoint, robot)
            raw, svc = float(np.median(raws)), float(np.median(svcs))
            overhead = raw / svc - 1.0
            pairs = raws / svcs - 1.0
            progress(f"{name}: raw {raw:.0f}, service {svc:.0f} steps/s ({100 * overhead:.1f} %)")
            spin = scene.substeps / raw
            floor = transport_floor(name, spin, windows, endpoint)
            progress(f"{name}: two puts alone {floor['two_puts_us']:.0f} us a period")
            if period == DEFAULT_PERIOD:
                rtt = lockstep_round_trip(name, count, endpoint, f"bench{name}ls")
                progress(f"{name}: lockstep median {np.median(rtt):.3f} ms")
            entry = {
                "control_period": period,
                "raw_steps_per_s": raw,
                "service_steps_per_s": svc,
                "overhead": overhead,
                "overhead_quartiles": [float(q) for q in np.percentile(pairs, [25, 75])],
                "windows": int(raws.size),
                "raw_x_realtime": raw * dt,
                "service_x_realtime": svc * dt,
                "substeps_per_period": scene.substeps,
                "physics_us_per_period": 1e6 * spin,
                "overhead_us_per_period": 1e6 * scene.substeps * (1 / svc - 1 / raw),
                "transport_floor": floor,
            }
            if period == DEFAULT_PERIOD:
                entry["lockstep_ms"] = {
                    "median": float(np.median(rtt)),
                    "p90": float(np.percentile(rtt, 90)),
                    "p99": float(np.percentile(rtt, 99)),
                    "n": int(rtt.size),
                }
                results[name] = entry
            else:
                longer[name] = entry
            r = entry
            iqr = r["overhead_quartiles"]
            rows.append(
                [
                    name,
                    f"{1000 * period:.0f}",
                    raw,
                    svc,
                    f"{100 * overhead:.1f} %",
                    f"{100 * iqr[0]:.0f}–{100 * iqr[1]:.0f} %",
                    f"{r['physics_us_per_period']:.0f}",
                    f"{r['overhead_us_per_period']:.0f}",
                    f"{floor['two_puts_us']:.0f}",
                    svc * dt,
                    *(
                        [float(np.median(rtt)), float(np.percentile(rtt, 99))]
                        if period == DEFAULT_PERIOD
                        else ["", ""]
                    ),
                ]
            )
    finally:
        stop(router)
    text = table(
        "sim: physics steps/s, raw loop vs the service's loop (one core, alternating "
        "windows, medians), and the lockstep round trip",
        [
            "scene",
            "period ms",
            "raw steps/s",
            "service steps/s",
            "overhead",
            "IQR",
            "physics µs/period",
            "overhead µs/period",
            "2 puts alone µs",
            "service ×RT",
            "lockstep ms p50",
            "p99",
        ],
        rows,
    )
    targets = {
        "service overhead <= 20% over raw stepping": all(
            r["overhead"] <= 0.20 for r in results.values()
        ),
        "beam >= 10x real time (service)": results["beam"]["service_x_realtime"] >= 10,
        "lockstep round trip <= 2 ms median": all(
            r["lockstep_ms"]["median"] <= 2.0 for r in results.values()
        ),
    }
    for k, v in targets.items():
        print(f"  target {k}: {'met' if v else 'NOT met'}")
    write(
        "sim",
        {"results": results, "longer_period": longer, "targets": targets, "table": text},
    )
    return 0 if all(targets.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
