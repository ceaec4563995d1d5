"""Benchmark of the cluster-space kinematics: one lead-follower control step for N followers,
vectorized against a per-robot Python loop, and one centralized 3-robot TriangleCentroid step.

Run from the repository root::

    .venv/bin/python bench/kinematics.py            # the full table (about a minute)
    .venv/bin/python bench/kinematics.py --quick    # N up to 1000, fewer repeats

One lead-follower step, for every follower at once, is what a fleet-level distributed law does
each control period:

1. forward kinematics ``(d, psi, phi)`` of every follower (``lf_kin``);
2. forward Jacobian blocks ``A, B`` (``lf_blocks``) and with them the measured cluster rates
   ``cdot = A rdot_l + B rdot_i`` (what a monitor displays);
3. the controller rate ``cdot_cmd = cdot_des + Kp wrap(c_des - c)`` (``ClusterController``);
4. the local inverse blocks ``M, C`` (``lf_local_inverse``);
5. the follower velocity mapping ``rdot_i = M rdot_l + C cdot_cmd``.

The loops compute the same five things one robot at a time, written the way a straightforward
implementation would be: "numpy per robot" builds each robot's 3x3 blocks as small numpy arrays
(the paper's eqs. 16-17 as matrices); "math per robot" uses only Python floats and ``math``.
All three are checked to agree before anything is timed. Timings are medians of repeats run
side by side (vectorized, loop, loop, vectorized, ...) in one process.

The centralized 3-robot step is ``cluster.control.centralized_command`` on a
``TriangleCentroid`` (kinematics, inverse Jacobian, controller, mapping and limit scaling), as
the centralized controller process runs it 20 times a second.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import sys
import time
import timeit
from collections.abc import Callable
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cluster.angles import wrap
from cluster.control import (
    ClusterController,
    Gains,
    VelocityLimits,
    centralized_command,
)
from cluster.lfkin import (
    lf_blocks,
    lf_invkin,
    lf_jacobian_apply,
    lf_kin,
    lf_local_inverse,
    lf_local_inverse_apply,
)
from cluster.triangle import TriangleCentroid

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
KP = 1.0
TWO_PI = 2.0 * math.pi


class Fleet:
    """Poses, velocities and desired blocks of a leader with N followers (star or chain)."""

    def __init__(self, topology: str, n_followers: int, seed: int = 0) -> None:
        n = n_followers + 1
        if topology == "star":
            self.parents = np.array([-1] + [0] * n_followers, dtype=np.int64)
        else:
            self.parents = np.arange(-1, n - 1, dtype=np.int64)
        rng = np.random.default_rng(seed)
        cb = np.column_stack([rng.uniform(0.5, 5.0, n), rng.uniform(-np.pi, np.pi, (n, 2))])
        cb[0] = (1.0, 2.0, 0.3)
        self.poses = lf_invkin(cb, self.parents)
        self.vels = rng.normal(0.0, 0.3, (n, 3))
        self.fol = np.flatnonzero(self.parents >= 0)
        self.par = self.parents[self.fol]
        k = self.fol.size
        self.c_des = cb[self.fol] + rng.normal(0.0, 0.1, (k, 3))
        self.c_des[:, 1:] = wrap(self.c_des[:, 1:])
        self.cd_des = rng.normal(0.0, 0.1, (k, 3))
        self.controller = ClusterController(np.tile([False, True, True], k), Gains(kp=KP))
        # plain Python copies for the loops (a per-robot implementation holds its own state)
        self.poses_l = self.poses.tolist()
        self.vels_l = self.vels.tolist()
        self.parents_l = self.parents.tolist()
        self.c_des_l = self.c_des.tolist()
        self.cd_des_l = self.cd_des.tolist()


def vectorized_step(f: Fleet) -> tuple[FloatArray, FloatArray]:
    """Steps 1-5 for every follower at once; returns (rdot, measured cdot), both (k, 3)."""
    cb = lf_kin(f.poses, f.parents)
    A, B = lf_blocks(f.poses, f.parents)
    fol, par = f.fol, f.par
    cdot_meas = (np.einsum("kij,kj->ki", A[fol], f.vels[par])
                 + np.einsum("kij,kj->ki", B[fol], f.vels[fol]))
    cdot = f.controller.rate(cb[fol].reshape(-1), f.c_des.reshape(-1), f.cd_des.reshape(-1),
                             0.05).reshape(-1, 3)
    M, C = lf_local_inverse(cb[fol], f.poses[par, 2])
    lv = f.vels[par]
    rdot = np.einsum("kij,kj->ki", M, lv) + np.einsum("kij,kj->ki", C, cdot)
    return rdot, cdot_meas


def vectorized_closed_step(f: Fleet) -> tuple[FloatArray, FloatArray]:
    """Steps 1-5 at once with the closed-form Jacobian products (no 3x3 blocks formed)."""
    cb = lf_kin(f.poses, f.parents)
    fol, par = f.fol, f.par
    cdot_meas = lf_jacobian_apply(f.poses, f.parents, f.vels)[fol]
    cdot = f.controller.rate(cb[fol].reshape(-1), f.c_des.reshape(-1), f.cd_des.reshape(-1),
                             0.05).reshape(-1, 3)
    rdot = lf_local_inverse_apply(cb[fol], f.poses[par, 2], f.vels[par], cdot)
    return rdot, cdot_meas


def _wrap1(a: float) -> float:
    w = math.pi - (math.pi - a) % TWO_PI
    return math.pi if w <= -math.pi else w


def loop_numpy_step(f: Fleet) -> tuple[FloatArray, FloatArray]:
    """Steps 1-5 one follower at a time, each robot's blocks as 3x3 numpy arrays."""
    k = f.fol.size
    rdot = np.empty((k, 3))
    cdot_meas = np.empty((k, 3))
    for row, i in enumerate(f.fol):
        lead = f.parents[i]
        pl, pi_ = f.poses[lead], f.poses[i]
        vl, vi = f.vels[lead], f.vels[i]
        dx, dy = pi_[0] - pl[0], pi_[1] - pl[1]
        d2 = dx * dx + dy * dy
        d = math.sqrt(d2)
        psi = math.atan2(dy, dx)
        c = np.array([d, psi, _wrap1(pi_[2])])
        B = np.array([[dx / d, dy / d, 0.0], [-dy / d2, dx / d2, 0.0], [0.0, 0.0, 1.0]])
        A = np.array([[-dx / d, -dy / d, 0.0], [dy / d2, -dx / d2, 0.0], [0.0, 0.0, 0.0]])
        cdot_meas[row] = A @ vl + B @ vi
        e = f.c_des[row] - c
        e[1], e[2] = _wrap1(e[1]), _wrap1(e[2])
        cdot = f.cd_des[row] + KP * e
        M = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]])
        cp, sp = math.cos(psi), math.sin(psi)
        C = np.array([[cp, -d * sp, 0.0], [sp, d * cp, 0.0], [0.0, 0.0, 1.0]])
        rdot[row] = M @ vl + C @ cdot
    return rdot, cdot_meas


def loop_math_step(f: Fleet) -> tuple[FloatArray, FloatArray]:
    """Steps 1-5 one follower at a time with Python floats only (blocks written out)."""
    P, V, par = f.poses_l, f.vels_l, f.parents_l
    rdot: list[tuple[float, float, float]] = []
    meas: list[tuple[float, float, float]] = []
    for row, i in enumerate(f.fol.tolist()):
        lead = par[i]
        xl, yl, _ = P[lead]
        xi, yi, thi = P[i]
        vxl, vyl, _ = V[lead]
        vxi, vyi, wi = V[i]
        dx, dy = xi - xl, yi - yl
        d2 = dx * dx + dy * dy
        d = math.sqrt(d2)
        psi = math.atan2(dy, dx)
        phi = _wrap1(thi)
        rvx, rvy = vxi - vxl, vyi - vyl  # B rdot_i + A rdot_l for a global bearing
        meas.append(((dx * rvx + dy * rvy) / d, (dx * rvy - dy * rvx) / d2, wi))
        dd, dpsi, dphi = f.c_des_l[row]
        sd, spsi, sphi = f.cd_des_l[row]
        cd = sd + KP * (dd - d)
        cpsi = spsi + KP * _wrap1(dpsi - psi)
        cphi = sphi + KP * _wrap1(dphi - phi)
        cp, sp = math.cos(psi), math.sin(psi)
        rdot.append((vxl + cp * cd - d * sp * cpsi, vyl + sp * cd + d * cp * cpsi, cphi))
    return np.array(rdot), np.array(meas)


def median_side_by_side(fns: list[Callable[[], object]], repeats: int) -> list[float]:
    """Median wall time (s) of each function over ``repeats`` interleaved rounds."""
    times: list[list[float]] = [[] for _ in fns]
    for _ in range(repeats):
        for k, fn in enumerate(fns):
            t0 = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t0)
    return [statistics.median(t) for t in times]


def centralized_step_us(repeats: int, number: int) -> dict[str, float]:
    """Median time (us) of one centralized TriangleCentroid step and of its parts."""
    D = TriangleCentroid(heading_offset=np.pi)
    rng = np.random.default_rng(1)
    r = D.random_configuration(rng)
    ref, rate = np.array([0.5, -0.2, 0.0]), np.array([0.3, 0.1, 0.0])
    c_des, cd_des = D.desired(ref, rate, {"p": 2.0, "q": 4.0, "beta": 0.0})
    ctl = ClusterController(D.angular, Gains())
    lim = VelocityLimits()
    c = D.kin(r)
    Ji = D.inverse_jacobian(c)
    cdot = ctl.rate(c, c_des, cd_des, 0.05)
    parts: dict[str, Callable[[], object]] = {
        "centralized_command (with limits)":
            lambda: centralized_command(D, r, c_des, cd_des, ctl, 0.05, lim),
        "centralized_command (no limits)":
            lambda: centralized_command(D, r, c_des, cd_des, ctl, 0.05),
        "  kin": lambda: D.kin(r),
        "  inverse_jacobian": lambda: D.inverse_jacobian(c),
        "  controller rate": lambda: ctl.rate(c, c_des, cd_des, 0.05),
        "  mapping J^-1 @ cdot": lambda: (Ji @ cdot).reshape(-1, 3),
    }
    out = {}
    for name, fn in parts.items():
        runs = timeit.repeat(fn, number=number, repeat=repeats)
        out[name] = statistics.median(runs) / number * 1e6
    return out


def machine() -> list[str]:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return [f"nproc: {os.cpu_count()}", f"CPU: {cpu}",
            f"Python {platform.python_version()}, numpy {np.__version__}",
            f"platform: {platform.platform()}"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="N up to 1000 and fewer repeats")
    args = ap.parse_args()
    sizes = [10, 100, 1000] if args.quick else [10, 100, 1000, 10000]

    print("## Machine\n")
    for line in machine():
        print(f"- {line}")
    print("\n## One lead-follower step for N followers (median, ms)\n")
    print("| topology | N | vectorized (blocks) | vectorized (closed form) "
          "| loop (numpy per robot) | loop (math per robot) | speed-up vs numpy loop "
          "(blocks / closed form) | speed-up vs math loop (blocks / closed form) |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for topology in ("star", "chain"):
        for N in sizes:
            f = Fleet(topology, N)
            ref = vectorized_step(f)
            for other in (vectorized_closed_step(f), loop_numpy_step(f), loop_math_step(f)):
                for a, b in zip(ref, other, strict=True):
                    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)
            repeats = 5 if args.quick else {10: 200, 100: 50, 1000: 15, 10000: 7}[N]
            tv, tc, tn, tm = median_side_by_side(
                [lambda f=f: vectorized_step(f), lambda f=f: vectorized_closed_step(f),
                 lambda f=f: loop_numpy_step(f), lambda f=f: loop_math_step(f)], repeats)
            print(f"| {topology} | {N} | {tv * 1e3:.3f} | {tc * 1e3:.3f} | {tn * 1e3:.2f} "
                  f"| {tm * 1e3:.2f} | {tn / tv:.0f}x / {tn / tc:.0f}x "
                  f"| {tm / tv:.1f}x / {tm / tc:.1f}x |")

    print("\n## One centralized 3-robot TriangleCentroid step (median, us)\n")
    print("| part | us |")
    print("|---|---:|")
    reps, number = (5, 2000) if args.quick else (15, 5000)
    for name, us in centralized_step_us(reps, number).items():
        print(f"| {name} | {us:.1f} |")


if __name__ == "__main__":
    main()
