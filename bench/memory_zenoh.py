"""The distributed units' memory on the beam over Zenoh, every service its own process,
measured from a recording of each run (the recorder, then offline).

    python bench/memory_zenoh.py [--quick]

The tour of bench/memory.py from a plain client, in both its protocols: for each
method a fresh lockstep beam stack (sim, tracker, estimator, controller, and the
recorder), targets A, B, C put on ``controller/target`` one after the other (each until
the controller says converged), then the sim stopped, A put, and the sim started again
(at home: the estimator keeps its model, as after any sim restart), so that the return
is the first visit's own leg.  From scratch (the second protocol), the estimator starts
from A0 = 0 (``SENSORIMOTOR_A0``), and after each leg but the last the client asks the
controller for its tour of the one pose it stands at (``controller/control {"op":
"explore", "poses": 1, ...}``) and waits for it to end.  From the recording:

- steps per leg: robot states from the put until the scaled error ‖(y − y*)/s‖ of the
  tracker's features is within 5% of the leg's first (median of 5), as in process;
- the error of the Jacobian held for A when the return starts: from the live
  ``estimator/state?x=<x_A>`` (x_A the estimator's own x when the first visit ended),
  queried once the sim has stopped (its ``at``: the units' own at x_A, the global
  methods' one Â), against the sim's sampled truth at the end of the first visit;
- the same from the recording replayed through the live estimator's own code up to the
  return's put (``replayed_error_at_A`` in the JSON); "replay = live" counts the runs
  whose replay gave the live Jacobians exactly (around the sim's restart, the new sim's
  first states and the tracker's last features of the old one can reach the estimator
  and the recorder in different orders, and a replay that differs there holds another
  A: hence the live query).

Writes bench/results/memory_zenoh.json.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import progress, quick_arguments, table, write
from memory import (
    PROBE_AMPLITUDE,
    PROTOCOLS,
    REGIONS,
    TOUR,
    median,
    memory_claims,
    relative_error,
    steps_cell,
)

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "shared"))
sys.path.insert(0, str(ROOT))  # (tests.harness: the local stack)
from sensorimotor.logic.loop import steps_to_within  # noqa: E402
from sensorimotor.messages import decode, decode_any  # noqa: E402
from sensorimotor.recording import mcapfile, replay  # noqa: E402
from tests.harness import LocalStack, wait_for  # noqa: E402

METHODS = ("distributed", "broyden", "kalman")
LEG_TIMEOUT = 60.0


def controller(stack) -> dict:
    ok, st = stack.query("controller/state?format=json", timeout=5.0)
    return st if ok else {}


def run_tour(method: str, path: Path, steps: int, scratch: bool = False) -> tuple[dict, dict]:
    """One method's tour (``scratch``: from A0 = 0, a one-pose tour after each leg but
    the last); returns the recorder's log times (s) of each put, and the live
    ``estimator/state`` at x_A (the estimator's x when the first visit ended, its
    ``at``) once the sim has stopped, before the return."""
    stack = LocalStack("mz" + method[:4], quiet=True)
    estimator_env = None
    if scratch:
        estimator_env = {"SENSORIMOTOR_A0": json.dumps([[0.0] * 4] * 2)}
    puts, x_a = {}, None
    try:
        stack.start("router")
        stack.start("recorder", "--folder", str(path.parent), "--path", str(path))
        stack.connect(timeout=30)
        stack.wait_alive("recorder", timeout=30)
        stack.start("sim", "--scene", "beam", "--mode", "lockstep")
        stack.start("tracker", "--scene", "beam")
        # (the tracker is this stack's sensor, not the scene's default camera)
        stack.start(
            "estimator", "--scene", "beam", "--method", method, "--sensors", "tracker",
            env=estimator_env,
        )  # fmt: skip
        stack.start("controller", "--scene", "beam", "--sensors", "tracker")
        stack.wait_alive("sim", "tracker", "estimator", "controller", timeout=90)
        wait_for(lambda: controller(stack).get("features") is not None, 60, "the loop")
        for k, region in enumerate(TOUR):
            if region == "restart":
                stack.stop("sim")
                time.sleep(0.5)  # (the estimator's last samples of the old sim)
                at = ",".join(repr(float(v)) for v in x_a)
                ok, held = stack.query(f"estimator/state?format=json;x={at}")
                if not ok:
                    raise RuntimeError(f"{method}: no estimator state: {held}")
                continue
            target = list(REGIONS[region])
            puts[f"{region}{k}"] = time.time()
            stack.client.put(stack.key("controller/target"), json.dumps({"target": target}))
            if "sim" not in stack.procs:
                # the return: A is the target before the sim comes back at home (else the
                # controller would drive it back to C first)
                time.sleep(0.2)
                stack.start("sim", "--scene", "beam", "--mode", "lockstep")
                stack.wait_alive("sim", timeout=60)
            time.sleep(0.5)
            deadline = time.monotonic() + LEG_TIMEOUT
            while controller(stack).get("status") != "converged":
                if time.monotonic() > deadline:
                    progress(f"{method}: {region} not converged in {LEG_TIMEOUT:.0f} s")
                    break
                time.sleep(0.2)
            time.sleep(steps * 0.01)  # a little more, for the window of the count
            if scratch and k < len(TOUR) - 1:  # (not after the return)
                local_observations(stack, method)
            if k == 0:  # where the first visit ended: the pose the return is judged at
                ok, st = stack.query("estimator/state?format=json")
                if not ok or st.get("x") is None:
                    raise RuntimeError(f"{method}: no estimator x after the first visit: {st}")
                x_a = st["x"]
        stack.query("recorder/control", json.dumps({"op": "stop"}))
    finally:
        stack.close()
    return puts, held


def local_observations(stack, method: str) -> None:
    """The controller's tour of the pose it stands at (n probes, out and back), to its end."""
    body = {"op": "explore", "poses": 1, "amplitude": PROBE_AMPLITUDE}
    ok, out = stack.query("controller/control", json.dumps(body), timeout=5.0)
    if not ok or not out.get("ok", False):
        raise RuntimeError(f"{method}: the controller refused the tour: {out}")
    deadline = time.monotonic() + LEG_TIMEOUT
    while controller(stack).get("tour") is not None:
        if time.monotonic() > deadline:
            stack.query("controller/control", json.dumps({"op": "explore", "cancel": True}))
            progress(f"{method}: the tour did not end in {LEG_TIMEOUT:.0f} s (cancelled)")
            break
        time.sleep(0.2)


def analyse(path: Path, method: str, puts: dict[str, float], held: dict) -> dict:
    contents = mcapfile.read(path)
    scale = None
    states, feats, truth = [], [], []
    for r in contents.records:
        t = r.log_ns / 1e9
        if r.topic == "robot/state":
            m = decode("robot_state", r.data)
            states.append((t, m.seq, m["x_target"]))
        elif r.topic == "sensors/tracker/features":
            m = decode("features", r.data)
            if m["y"] is not None:
                feats.append((t, m["y"]))
        elif r.topic == "controller/state" and scale is None:
            body = decode_any(r.data)
            scale = np.asarray(body["error_scale"], dtype=float)
        elif r.topic == "sim/jacobian":
            truth.append((t, decode_any(r.data)))
    order = list(puts)
    legs = {}
    for i, name in enumerate(order):
        start, end = puts[name], puts[order[i + 1]] if i + 1 < len(order) else float("inf")
        y_star = np.asarray(REGIONS[name[0]], dtype=float)
        errors = [float(np.linalg.norm((y - y_star) / scale)) for t, y in feats if start <= t < end]
        legs[name] = steps_to_within(errors, 0)
    first, back = order[0], order[-1]
    # x_A and the truth at the end of the first visit (the last ones before the next put)
    x_a = [x for t, _, x in states if t < puts[order[1]]][-1]
    true_a = [b for t, b in truth if t < puts[order[1]]][-1]
    A_true = np.asarray(true_a["jacobian"], dtype=float)
    # what the live estimator held for A when the return began: its own code, replayed
    cut = mcapfile.Contents(
        records=[r for r in contents.records if r.log_ns / 1e9 < puts[back]],
        metadata=contents.metadata,
    )
    live = replay.live_of(contents)
    res = replay.replay_method(cut, live, method)
    f = res.fusion
    A = f.jacobian(x_a)  # the units' own at x_A; a global method's current one
    return {
        "method": method,
        "steps": legs,
        "first_visit": legs[first],
        "return": legs[back],
        "held_error_at_A": relative_error(np.asarray(held["at"]["jacobian"]), A_true, f.fscale),
        # (the live x_A against the recording's last robot state before the next put)
        "x_a_live_vs_recorded": float(np.max(np.abs(np.subtract(held["at"]["x"], x_a)))),
        "replayed_error_at_A": relative_error(A, A_true, f.fscale),
        "replay_vs_live": res.live_match,
        "replay_compared": res.live_compared,
    }


def summarise(runs: list[dict], protocol: str, runs_per: int) -> tuple[str, dict]:
    """One protocol's table (medians over runs) and its two claims."""
    rows = []
    for method in METHODS:
        mine = [r for r in runs if r["method"] == method]
        exact = sum(r["replay_vs_live"] is not None and r["replay_vs_live"] <= 1e-9 for r in mine)
        rows.append(
            [
                method,
                steps_cell(mine, "first_visit"),
                steps_cell(mine, "return"),
                median(mine, "held_error_at_A")[0],
                f"{exact} of {len(mine)}",
            ]
        )
    how = (
        "from A0 = 0, with local observations (a one-pose tour after each leg)"
        if protocol == "scratch"
        else "from the scene's A0, servoing only"
    )
    text = table(
        f"beam over Zenoh (lockstep, tracker), {how}: the tour A → B → C → sim restart → A, "
        f"{runs_per} runs each (medians)",
        [
            "method",
            "steps, first visit to A",
            "steps, return to A",
            "error of Â held for A",
            "replay = live",
        ],
        rows,
    )
    held = {r[0]: r[3] for r in rows}
    return text, memory_claims(runs, held, protocol == "scratch")


def main(argv=None) -> int:
    _, seeds = quick_arguments(__doc__, seeds=3, quick_seeds=1, runs=True, argv=argv)
    runs_per = len(seeds)
    steps = 40
    runs, tables, claims = [], [], {}
    with tempfile.TemporaryDirectory() as tmp:
        for protocol, scratch in PROTOCOLS:
            these = []
            for method in METHODS:
                for k in range(runs_per):
                    progress(f"{protocol}: {method}, the tour over Zenoh, run {k + 1}/{runs_per}")
                    path = Path(tmp) / f"{protocol}-{method}{k}.mcap"
                    r = analyse(path, method, *run_tour(method, path, steps, scratch))
                    these.append({**r, "protocol": protocol})
            text, held = summarise(these, protocol, runs_per)
            runs += these
            tables.append(text)
            claims |= held
    for k, v in claims.items():
        print(f"  {k}: {'holds' if v else 'does NOT hold'}")
    write("memory_zenoh", {"runs": runs, "tables": tables, "targets": claims})
    return 0


if __name__ == "__main__":
    sys.exit(main())
