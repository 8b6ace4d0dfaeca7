"""Closed-loop benchmark over Zenoh: every service a process on this machine.

    python bench/closed_loop.py [--quick]

- lockstep cycles per second (robot states per wall second, each one a command answered
  after its features and an estimator update), with the camera and with the tracker;
- realtime latency from a sensor's features to the command that answers them (both
  seen by this client on arrival; the command carries the sim time of the state it
  answers), p50 and p99;
- lockstep steps to converge (within 5% of the initial error, median of 5) of each
  estimation method from the crude A0, against an oracle that feeds the controller the
  sim/jacobian truth each step, in both scenes.

Targets: >= 100 cycles/s with the tracker; p99 latency <= 5 ms; Kalman <= 1.4x oracle.
Writes bench/results/closed_loop.json.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy as np
from _common import progress, table, write

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from sensorimotor.logic.loop import steps_to_within  # noqa: E402
from sensorimotor.messages import decode, encode  # noqa: E402
from sensorimotor.scenes import scene_class  # noqa: E402
from tests.harness import LocalStack, wait_for  # noqa: E402

SENSORS = {"beam": ["camera"], "ultrasound": ["camera", "force", "ultrasound"]}
METHODS = ("broyden", "gradient", "kalman", "distributed", "combined", "parametric")


class Stack(LocalStack):
    """The services as quiet processes, with the client as ``session``."""

    def __init__(self, robot: str):
        super().__init__(robot, quiet=True)
        self.start("router")

    @property
    def session(self):
        return self.client


def stack_for(
    scene,
    mode,
    sensors,
    method="kalman",
    estimator=True,
    robot="bench",
    controller=True,
    seed=None,
    estimator_env=None,
    sensor_args=None,
):
    """The stack, connected and alive; ``seed``: the sensors' noise seeds are
    100·seed + their place (default: each sensor's own); ``estimator_env``: settings of
    the estimator's from the environment (``SENSORIMOTOR_A0``); ``sensor_args``: more
    arguments of a sensor kind's service (``{"camera": ["--option", "output=..."]}``)."""
    s = Stack(robot)
    try:
        s.start("sim", "--scene", scene, "--mode", mode)
        for i, k in enumerate(sensors):
            seeded = [] if seed is None else ["--seed", str(100 * seed + i)]
            s.start(k, "--scene", scene, *seeded, *(sensor_args or {}).get(k, []))
        if estimator:
            s.start("estimator", "--scene", scene, "--method", method, env=estimator_env)
        if controller:
            s.start("controller", "--scene", scene)
        s.connect()
        s.wait_alive(
            "sim",
            *(["controller"] if controller else []),
            *sensors,
            *(["estimator"] if estimator else []),
            timeout=60,
        )
    except BaseException:
        s.close()  # no service outlives a stack that did not come up
        raise
    return s


def converged_then_read(s, timeout: float, poll: float) -> tuple:
    """Wait for the stack's loop to converge (``LocalStack.wait_converged``; a timeout is
    said, and gives None, None), then read the estimator's state and the sim's true
    Jacobian; the stack is closed either way.  Returns (controller state, its counts at
    the first converged reading, estimator state, sim/jacobian)."""
    try:
        try:
            st, first = s.wait_converged(timeout, poll=poll)
        except TimeoutError as exc:
            progress(str(exc))
            st = first = None
        _, est = s.query("estimator/state?format=json")
        _, truth = s.query("sim/jacobian?format=json")
    finally:
        s.close()
    return st, first, est, truth


def lockstep_rate(sensor: str, seconds: float) -> float:
    s = stack_for("beam", "lockstep", [sensor], robot=f"rate{sensor}")
    try:
        seqs = []
        sub = s.session.declare_subscriber(
            s.key("robot/state"),
            lambda x: seqs.append(
                (time.monotonic(), decode("robot_state", x.payload.to_bytes()).seq)
            ),
        )
        time.sleep(2.0)  # warm up: the loop is already running (the controller kicks it)
        n0 = len(seqs)
        time.sleep(seconds)
        sub.undeclare()
        (t0, s0), (t1, s1) = seqs[n0], seqs[-1]
        return (s1 - s0) / (t1 - t0)
    finally:
        s.close()


def realtime_latency(seconds: float) -> dict:
    s = stack_for("beam", "realtime", ["tracker"], robot="latency")
    try:
        feats: dict[float, float] = {}
        lat: list[float] = []
        lock = threading.Lock()

        def on_features(x):
            now = time.perf_counter()
            m = decode("features", x.payload.to_bytes())
            with lock:
                feats[round(m.t, 6)] = now

        def on_command(x):
            now = time.perf_counter()
            m = decode("command", x.payload.to_bytes())
            with lock:
                f = feats.pop(round(m.t, 6), None)
            if f is not None:
                lat.append(now - f)

        subs = [
            s.session.declare_subscriber(s.key("sensors/*/features"), on_features),
            s.session.declare_subscriber(s.key("robot/command"), on_command),
        ]
        time.sleep(seconds)
        for x in subs:
            x.undeclare()
        a = np.array(lat) * 1e3
        return {
            "samples": int(a.size),
            "p50_ms": float(np.percentile(a, 50)),
            "p99_ms": float(np.percentile(a, 99)),
            "max_ms": float(a.max()),
        }
    finally:
        s.close()


def steps_to_converge(scene: str, method: str, steps: int) -> dict:
    """Lockstep from home: errors per state seq, from the features this client sees."""
    oracle = method == "oracle"
    s = stack_for(
        scene,
        "lockstep",
        SENSORS[scene],
        method=method,
        estimator=not oracle,
        robot=f"conv{scene}{method}",
        controller=False,  # started once this client listens: the error from the start
    )
    try:
        d = scene_class(scene).feature_set()
        target = np.asarray(d.target)
        latest: dict[str, float] = {}
        err: dict[int, float] = {}
        states: list = []
        lock = threading.Lock()

        def on_features(x):
            m = decode("features", x.payload.to_bytes())
            if m["y"] is None:
                return
            with lock:
                for n, v in zip(m["names"], m["y"], strict=True):
                    latest[n] = v
                if all(n in latest for n in d.names):
                    y = np.array([latest[n] for n in d.names])
                    err[m["state_seq"]] = float(np.linalg.norm(y - target))

        subs = [s.session.declare_subscriber(s.key("sensors/*/features"), on_features)]
        wait_for(lambda: err, timeout=30, what="the features of the home pose")
        s.start("controller", "--scene", scene)
        if oracle:
            subs.append(
                s.session.declare_subscriber(s.key("robot/state"), lambda x: states.append(1))
            )
            pub = s.session.declare_publisher(s.key("estimator/jacobian"))
            seen, k = 0, 0
            deadline = time.monotonic() + 120
            while len(err) < steps and time.monotonic() < deadline:
                if len(states) > seen:
                    seen = len(states)
                    r = next(iter(s.session.get(s.key("sim/jacobian"), timeout=5.0))).ok
                    if r is None:  # busy or gone: ask again at the next state
                        continue
                    J, t = decode_jacobian(r.payload.to_bytes())
                    k += 1
                    pub.put(
                        encode(
                            "jacobian",
                            t=t,  # (the controller dates Â by it: stale 3 periods on)
                            seq=k,
                            source="oracle",
                            method="oracle",
                            features=list(d.names),
                            names=list(scene_class(scene).task_names),
                            jacobian=J,
                            updates=k,
                        )
                    )
                time.sleep(0.0005)
        else:
            deadline = time.monotonic() + 120
            while len(err) < steps and time.monotonic() < deadline:
                time.sleep(0.05)
        for x in subs:
            x.undeclare()
        e = np.array([err[q] for q in sorted(err)])
        n = steps_to_within(e)
        return {
            "scene": scene,
            "method": method,
            "steps": n,
            "initial_error": float(e[0]),
            "final_ratio": float(np.median(e[-10:]) / e[0]),
        }
    finally:
        s.close()


def decode_jacobian(raw: bytes) -> tuple[np.ndarray, float]:
    """The sim's ground truth and the sim time of the state it is for."""
    import msgpack

    from sensorimotor import arrays

    body = msgpack.unpackb(raw, raw=False)
    J = body["jacobian"]
    J = arrays.decode("jacobian", J) if arrays.is_encoded(J) else np.asarray(J, dtype=float)
    return J, float(body["t"])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    secs = 4.0 if a.quick else 10.0
    rates = {}
    for sensor in ("camera", "tracker"):
        progress(f"lockstep rate with the {sensor}")
        rates[sensor] = lockstep_rate(sensor, secs)
    progress("realtime latency")
    latency = realtime_latency(secs)
    table(
        "closed loop over Zenoh, all services as processes (2 cores)",
        ["measure", "value", "target", "met"],
        [
            ["lockstep cycles/s, camera", rates["camera"], "", ""],
            [
                "lockstep cycles/s, tracker",
                rates["tracker"],
                ">= 100",
                "yes" if rates["tracker"] >= 100 else "NO",
            ],
            ["features → command p50 ms", latency["p50_ms"], "", ""],
            [
                "features → command p99 ms",
                latency["p99_ms"],
                "<= 5",
                "yes" if latency["p99_ms"] <= 5 else "NO",
            ],
        ],
    )
    conv = []
    for scene in ("beam", "ultrasound"):
        for method in ("oracle", *METHODS):
            progress(f"convergence {scene} {method}")
            conv.append(steps_to_converge(scene, method, 60 if a.quick else 100))
    rows, ratios = [], {}
    for scene in ("beam", "ultrasound"):
        o = next(c for c in conv if c["scene"] == scene and c["method"] == "oracle")["steps"]
        for c in (c for c in conv if c["scene"] == scene):
            r = None if c["steps"] is None or not o else c["steps"] / o
            ratios[f"{scene}/{c['method']}"] = r
            rows.append(
                [
                    scene,
                    c["method"],
                    "never" if c["steps"] is None else c["steps"],
                    "—" if r is None else f"{r:.2f}",
                    c["final_ratio"],
                ]
            )
    table(
        "lockstep steps to within 5% of the initial error (one run each)",
        ["scene", "method", "steps", "× oracle", "final ‖e‖/‖e0‖"],
        rows,
    )
    write(
        "closed_loop",
        {
            "lockstep_cycles_per_s": rates,
            "latency": latency,
            "convergence": conv,
            "steps_over_oracle": ratios,
        },
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
