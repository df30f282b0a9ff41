#!/usr/bin/env python3
"""SciPy SLSQP on the 6-shape correspondence problem of `aorta-ssm bench --workload optimize`.

The problem (DL, its gradient, the det J constraints) comes from `aorta-ssm objective-pipe`
(protocol in src/cli/pipe.rs); this script only drives scipy.optimize.minimize(method="SLSQP")
from the identity and prints one JSON object comparable with our optimizer's result
(`aorta-ssm objective-pipe --run-ours`, or `aorta-ssm bench --workload optimize`).

Run (numpy and scipy from PyPI: `pip install numpy scipy`):

    export CARGO_TARGET_DIR=/var/tmp/aorta-ssm-ci-target
    cargo build --bin aorta-ssm
    python3 tools/slsqp_compare.py --binary $CARGO_TARGET_DIR/debug/aorta-ssm \
        --constraints grid --out slsqp.json 2> slsqp.log

`--constraints bernstein` (every Bernstein coefficient of det J between det_min and det_max:
16,000 constraints for 6 shapes), `bernstein-lower` (8,000) or `grid` (det J >= det_min on a
21 x 21 grid per shape, the paper's form: 2,205). `--maxiter 1` measures one iteration.
`--time-limit S` stops after S seconds (at an iteration's end) and reports the last iterate.
Progress (iteration, DL, seconds) goes to stderr.
"""

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np
import scipy
from scipy.optimize import minimize


class PipeDied(RuntimeError):
    pass


class Pipe:
    """The `objective-pipe` child process, with call counts and the time spent waiting on it."""

    def __init__(self, binary, constraints, grid):
        cmd = [binary, "objective-pipe", "--constraints", constraints, "--grid", str(grid)]
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        t = time.perf_counter()
        line = self.proc.stdout.readline()
        self.setup_seconds = time.perf_counter() - t
        if not line:
            raise PipeDied("objective-pipe exited before its header")
        self.header = json.loads(line)
        if "error" in self.header:
            raise PipeDied(self.header["error"])
        self.n = self.header["n_params"]
        self.m = self.header["constraints"]["count"]
        self.counts = {"f": 0, "v": 0, "c": 0, "e": 0}
        self.seconds = {"f": 0.0, "v": 0.0, "c": 0.0, "e": 0.0}

    def _send(self, command, x):
        x = np.ascontiguousarray(x, dtype="<f8")
        if x.shape != (self.n,):
            raise ValueError(f"x has shape {x.shape}, expected ({self.n},)")
        self.proc.stdin.write(command + x.tobytes())
        self.proc.stdin.flush()

    def _read(self, count):
        want = 8 * count
        buf = self.proc.stdout.read(want)
        if len(buf) != want:
            rest = buf + self.proc.stdout.read()
            raise PipeDied(f"short answer ({len(buf)} of {want} bytes): {rest[-500:]!r}")
        return np.frombuffer(buf, dtype="<f8")

    def _timed(self, key, fn):
        t = time.perf_counter()
        try:
            return fn()
        finally:
            self.seconds[key] += time.perf_counter() - t
            self.counts[key] += 1

    def value_and_gradient(self, x):
        def go():
            self._send(b"f", x)
            a = self._read(1 + self.n)
            return float(a[0]), a[1:].copy()

        return self._timed("f", go)

    def constraint_values(self, x):
        def go():
            self._send(b"v", x)
            return self._read(self.m).copy()

        return self._timed("v", go)

    def constraint_jacobian(self, x):
        def go():
            self._send(b"c", x)
            values = self._read(self.m).copy()
            jac = self._read(self.m * self.n).reshape(self.m, self.n).copy()
            return values, jac

        return self._timed("c", go)

    def evaluate(self, x):
        def go():
            self._send(b"e", x)
            line = self.proc.stdout.readline()
            if not line:
                raise PipeDied("no answer to e")
            out = json.loads(line)
            if "error" in out:
                raise PipeDied(out["error"])
            return out

        return self._timed("e", go)

    def close(self):
        try:
            self.proc.stdin.write(b"q")
            self.proc.stdin.close()
        except BrokenPipeError:
            pass
        return self.proc.wait()


class TimeLimit(Exception):
    pass


def gsc(evaluation, modes=3):
    """G/S/C with standard errors at 1..modes modes, from an `e` line's evaluation."""

    def pick(curve):
        return [{"modes": p["modes"], "value": p["value"], "std_error": p["std_error"]}
                for p in curve[:modes]]

    return {
        "generalization_mm": pick(evaluation["generalization"]),
        "specificity_mm": pick(evaluation["specificity"]),
        "compactness_mm2": pick(evaluation["compactness"]),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--binary", default=os.path.join(
        os.environ.get("CARGO_TARGET_DIR", "target"), "debug", "aorta-ssm"))
    ap.add_argument("--constraints", default="grid",
                    choices=["bernstein", "bernstein-lower", "grid"])
    ap.add_argument("--grid", type=int, default=21)
    ap.add_argument("--maxiter", type=int, default=500)
    ap.add_argument("--ftol-rel", type=float, default=1e-6,
                    help="ftol = this x DL0 (SciPy's ftol is absolute; ours is relative to DL0)")
    ap.add_argument("--time-limit", type=float, default=None)
    ap.add_argument("--no-identity", action="store_true",
                    help="skip the G/S/C evaluation of the identity correspondence")
    ap.add_argument("--out", default=None, help="also write the JSON object here")
    args = ap.parse_args()

    load_start = os.getloadavg()
    pipe = Pipe(args.binary, args.constraints, args.grid)
    h = pipe.header
    x0 = np.array(h["x0"], dtype=float)
    dl0 = h["dl0"]
    ftol = args.ftol_rel * dl0
    print(f"n={pipe.n} m={pipe.m} ({h['constraints']['kind']}) DL0={dl0} ftol={ftol} "
          f"setup {pipe.setup_seconds:.1f} s", file=sys.stderr, flush=True)

    # DL of recent points, so the callback finds its iterate's DL without another request.
    recent = {}

    def fun(x):
        f, g = pipe.value_and_gradient(x)
        if len(recent) > 64:
            recent.clear()
        recent[x.tobytes()] = f
        return f, g

    cons = {
        "type": "ineq",
        "fun": pipe.constraint_values,
        "jac": lambda x: pipe.constraint_jacobian(x)[1],
    }

    history = [dl0]
    iterates = {"last": x0.copy()}
    callback_evals = [0]
    t0 = time.perf_counter()
    stopped = [False]

    def callback(xk):
        f = recent.get(xk.tobytes())
        if f is None:
            callback_evals[0] += 1
            f, _ = pipe.value_and_gradient(xk)
        history.append(f)
        iterates["last"] = np.array(xk, copy=True)
        el = time.perf_counter() - t0
        print(f"iteration {len(history) - 1} DL {f:.12g} at {el:.1f} s", file=sys.stderr,
              flush=True)
        if args.time_limit is not None and el > args.time_limit:
            stopped[0] = True
            raise TimeLimit()

    result = None
    error = None
    try:
        result = minimize(fun, x0, jac=True, method="SLSQP", constraints=[cons],
                          callback=callback,
                          options={"maxiter": args.maxiter, "ftol": ftol, "disp": False})
    except (TimeLimit, StopIteration):
        stopped[0] = True
    except Exception as e:  # a dead pipe: report what was reached
        error = repr(e)
    seconds = time.perf_counter() - t0
    pipe_seconds = sum(pipe.seconds[k] for k in ("f", "v", "c"))
    x = np.asarray(result.x) if result is not None else iterates["last"]

    final = pipe.evaluate(x) if error is None else None
    values = pipe.constraint_values(x) if error is None else None
    identity = None
    if not args.no_identity and error is None:
        identity = pipe.evaluate(x0)
    load_end = os.getloadavg()
    rc = pipe.close()

    iterations = int(result.nit) if result is not None else len(history) - 1
    out = {
        "method": "scipy SLSQP",
        "scipy": scipy.__version__,
        "numpy": np.__version__,
        "binary": args.binary,
        "constraints": h["constraints"],
        "det_min": h["det_min"],
        "det_max": h["det_max"],
        "n_params": pipe.n,
        "maxiter": args.maxiter,
        "ftol": ftol,
        "time_limit": args.time_limit,
        "stopped_by_time_limit": stopped[0],
        "error": error,
        "status": int(result.status) if result is not None else None,
        "message": str(result.message) if result is not None else None,
        "success": bool(result.success) if result is not None else False,
        "iterations": iterations,
        "nfev": int(result.nfev) if result is not None else None,
        "njev": int(result.njev) if result is not None else None,
        "pipe_requests": pipe.counts,
        "pipe_seconds_by_request": pipe.seconds,
        "callback_evaluations": callback_evals[0],
        "setup_seconds": pipe.setup_seconds,
        "seconds": seconds,
        "seconds_in_pipe": pipe_seconds,
        "seconds_in_scipy": seconds - pipe_seconds,
        "seconds_per_iteration": seconds / max(iterations, 1),
        "dl_initial": dl0,
        "dl_final": final["dl"] if final else history[-1],
        "dl_history": history,
        "max_violation": float(max(0.0, -values.min())) if values is not None else None,
        "min_constraint": float(values.min()) if values is not None else None,
        "bernstein_min": final["bernstein_min"] if final else None,
        "bernstein_max": final["bernstein_max"] if final else None,
        "certificate": final["certificate"] if final else None,
        "gsc_optimized": gsc(final["evaluation"]) if final else None,
        "gsc_identity": gsc(identity["evaluation"]) if identity else None,
        "load_average_start": load_start,
        "load_average_end": load_end,
        "pipe_exit_code": rc,
    }
    text = json.dumps(out)
    print(text)
    if args.out:
        with open(args.out, "w") as fh:
            fh.write(text + "\n")
    return 0 if error is None else 1


if __name__ == "__main__":
    sys.exit(main())
