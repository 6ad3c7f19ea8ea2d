"""Speed of the traditional-rig fit (paper Eq. 8) against scipy on the same problem.

For 9,000 frames of the default synthetic subject, prints the 3-DOF fit's
seconds and peak memory with usdjaw (pyceres, frames eliminated), then the
same objective solved jointly by ``scipy.optimize.least_squares`` (trf,
sparse analytic Jacobian), with both final costs.

Each solver runs in its own process so peak memory (max RSS) is its own.
Targets: usdjaw <= 5 s, >= 3x faster than scipy, < 1 GB, same cost within 0.1%.

    python benchmarks/fit_traditional.py [--frames 9000] [--rig 3dof]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time

import numpy as np


def load_problem(frames: int):
    from usdjaw.capture.synthetic.subject import make_subject

    subject = make_subject(frames=frames, seed=0)
    lm = subject.landmarks
    return subject.corpus_poses, lm.frame, lm.reach


def run_usdjaw(poses, frame, reach, rig):
    from usdjaw.solve.traditional import fit_traditional

    t0 = time.perf_counter()
    fit = fit_traditional(poses, frame, rig, rotation_scale=reach)
    return time.perf_counter() - t0, fit.cost


def run_scipy(poses, frame, reach, rig):
    from scipy.optimize import least_squares
    from scipy.sparse import csr_matrix

    from usdjaw.solve.traditional import ORIGIN_PRIOR_WEIGHT, RIG_DOFS, rig_residuals
    from usdjaw.solve.transforms import invert_rigid, rig_params_from_matrix

    dofs = list(RIG_DOFS[rig])
    k, n = len(dofs), len(poses)
    local = invert_rigid(frame) @ poses @ frame
    root_lambda = np.sqrt(ORIGIN_PRIOR_WEIGHT)

    def prior(o):
        # lambda * soft-L1 as a sum of squares: r = sqrt(lambda) g(s) o with
        # g(s)^2 = 2 (sqrt(1+s) - 1) / s, so |r|^2 = 2 lambda (sqrt(1+s) - 1).
        s = o @ o
        if s < 1e-12:
            return root_lambda * o, root_lambda * np.eye(3)
        h = 2 * (np.sqrt(1 + s) - 1) / s
        dh = (s / np.sqrt(1 + s) - 2 * (np.sqrt(1 + s) - 1)) / s**2
        g = np.sqrt(h)
        return root_lambda * g * o, root_lambda * (g * np.eye(3) + np.outer(o, o) * dh / g)

    def unpack(x):
        theta = np.zeros((n, 6))
        theta[:, dofs] = x[:-3].reshape(n, k)
        return theta, x[-3:]

    def fun(x):
        theta, o = unpack(x)
        res = rig_residuals(local, theta, o, reach, False)[0]
        return np.concatenate([res.ravel(), prior(o)[0]])

    rows = np.repeat(np.arange(12 * n), k + 3)
    cols = np.concatenate(
        [np.broadcast_to(np.arange(k), (n, 12, k)) + k * np.arange(n)[:, None, None],
         np.broadcast_to(n * k + np.arange(3), (n, 12, 3))],
        axis=2,
    ).ravel()
    rows = np.concatenate([rows, np.repeat(12 * n + np.arange(3), 3)])
    cols = np.concatenate([cols, np.tile(n * k + np.arange(3), 3)])

    def jac(x):
        theta, o = unpack(x)
        _, d_params, d_origin = rig_residuals(local, theta, o, reach, True)
        data = np.concatenate([d_params[:, :, dofs], d_origin], axis=2).ravel()
        data = np.concatenate([data, prior(o)[1].ravel()])
        return csr_matrix((data, (rows, cols)), shape=(12 * n + 3, n * k + 3))

    x0 = np.concatenate([rig_params_from_matrix(local, np.eye(4))[:, dofs].ravel(), np.zeros(3)])
    t0 = time.perf_counter()
    out = least_squares(fun, x0, jac=jac, method="trf", tr_solver="lsmr", x_scale="jac",
                        ftol=1e-12, xtol=1e-12, gtol=1e-12)
    return time.perf_counter() - t0, float(out.cost)


def worker(which: str, frames: int, rig: str) -> None:
    poses, frame, reach = load_problem(frames)
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    seconds, cost = {"usdjaw": run_usdjaw, "scipy": run_scipy}[which](poses, frame, reach, rig)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps({"seconds": seconds, "cost": cost, "peak_mb": peak / 1024, "base_mb": base / 1024}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=9000)
    parser.add_argument("--rig", default="3dof")
    parser.add_argument("--worker", choices=["usdjaw", "scipy"], help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        worker(args.worker, args.frames, args.rig)
        return
    results = {}
    for which in ("usdjaw", "scipy"):
        out = subprocess.run(
            [sys.executable, __file__, "--worker", which, "--frames", str(args.frames), "--rig", args.rig],
            check=True, capture_output=True, text=True,
        )
        results[which] = json.loads(out.stdout.strip().splitlines()[-1])
    u, s = results["usdjaw"], results["scipy"]
    print(f"traditional {args.rig} fit, {args.frames} frames of the default synthetic subject")
    print(f"  {'solver':<32} {'seconds':>8} {'peak MB':>8} {'cost':>16}")
    print(f"  {'usdjaw (pyceres, frames elim.)':<32} {u['seconds']:8.3f} {u['peak_mb']:8.0f} {u['cost']:16.6f}")
    print(f"  {'scipy least_squares trf sparse':<32} {s['seconds']:8.3f} {s['peak_mb']:8.0f} {s['cost']:16.6f}")
    print(f"  speed-up vs scipy: {s['seconds'] / u['seconds']:.1f}x (target >= 3x, usdjaw <= 5 s)")
    print(f"  cost difference: {abs(u['cost'] - s['cost']) / s['cost'] * 100:.4f}% (target <= 0.1%)")
    print(f"  usdjaw peak memory: {u['peak_mb']:.0f} MB (process max RSS; target < 1024 MB)")


if __name__ == "__main__":
    main()
