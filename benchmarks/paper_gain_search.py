"""Search the paper law's gains for a set that is stable at hover (docs/paper_law.md).

Run ``python benchmarks/paper_gain_search.py [--values 0.1,0.2,...]`` (a few seconds).

The law enters the plant only through ``fb = K r_E + e_p + Lambda e_v =
(K Lambda + I) e_p + (K + Lambda) e_v`` (eq. 52), so ``u`` is affine in the four numbers
``a_b = k_b lam_b + 1`` and ``c_b = k_b + lam_b`` (b = position, attitude), and so is its
linearisation at hover: ``du/dz = K_0 + sum_b a_b K_a,b + c_b K_c,b``. The script measures
those five matrices once per ``D_E`` (from finite-difference Jacobians at five gain sets),
checks the affine model against a sixth, and then evaluates every set of the grid
``lam_p x lam_att x k_p x k_att`` by the eigenvalues of the linear closed loop, continuous and
under the 1 ms zero-order hold. A set is stable if both are (all real parts < 0 and the
spectral radius < 1). It prints the count, the sets with the largest stability margin and the
verdict on any set given with ``--check``. ``Gamma`` is not searched: ``Theta_r`` enters
neither ``tau`` nor ``u``. ``--circle`` also flies the circle (core loop, 1 ms) with the
checked sets and the widest-margin set of the printed ``D_E``, and prints their EE RMSE.
"""
from __future__ import annotations

import argparse
import itertools
import time

import numpy as np


from paper_analysis import H, Hover, law_gain, plant_linearisation, summarise_run, zoh  # noqa: E402
from uavarm.core.closed_loop import LoopConfig, run_loop  # noqa: E402

DEFAULT_VALUES = (0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0)
# The gain sets that identify the affine model: (lam_p, lam_att, k_p, k_att).
_PROBES = ((1.0, 1.0, 1.0, 1.0), (2.0, 1.0, 1.0, 1.0), (1.0, 2.0, 1.0, 1.0), (3.0, 1.0, 2.0, 1.0),
           (1.0, 3.0, 1.0, 2.0))
_CHECK = (0.7, 13.0, 4.0, 25.0)


def _gains(kinematics, g):
    return {"paper.lam_p": g[0], "paper.lam_att": g[1], "paper.k_p": g[2], "paper.k_att": g[3],
            "paper.kinematics": kinematics}


def _coeffs(g):
    lp, la, kp, ka = g
    return np.array([1.0, kp * lp + 1.0, ka * la + 1.0, kp + lp, ka + la])


class AffineLaw:
    """``du/dz`` at hover as an affine function of the four gain combinations."""

    def __init__(self, kinematics: int):
        Ks = [law_gain(Hover(_gains(kinematics, g))) for g in _PROBES]
        C = np.array([_coeffs(g) for g in _PROBES])  # 5 x 5
        self.basis = np.tensordot(np.linalg.inv(C), np.array(Ks), axes=1)  # 5 x 6 x 16
        K_check = law_gain(Hover(_gains(kinematics, _CHECK)))
        err = np.max(np.abs(self.gain(_CHECK) - K_check)) / np.max(np.abs(K_check))
        if err > 1e-6:
            raise RuntimeError(f"the law's gain is not affine in the gain combinations (rel. error {err:.2e})")
        self.check_error = err

    def gain(self, g) -> np.ndarray:
        return np.tensordot(_coeffs(g), self.basis, axes=1)


def evaluate(A, B, Phi, Gam, law: AffineLaw, g):
    Ku = law.gain(g)
    ec = np.linalg.eigvals(A + B @ Ku)
    ed = np.linalg.eigvals(Phi + Gam @ Ku)
    return float(np.max(ec.real)), float(np.max(np.abs(ed)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--values", default=",".join(f"{v:g}" for v in DEFAULT_VALUES),
                    help="grid values for each of lam_p, lam_att, k_p, k_att (1/s)")
    ap.add_argument("--check", action="append", default=["0.5,30,2,30"],
                    help="a set lam_p,lam_att,k_p,k_att to report on (repeatable)")
    ap.add_argument("--top", type=int, default=5)
    ap.add_argument("--circle", action="store_true",
                    help="also fly the circle with the checked sets and the widest-margin set")
    args = ap.parse_args(argv)
    values = [float(v) for v in args.values.split(",")]
    t0 = time.perf_counter()
    A, B = plant_linearisation(Hover())
    Phi, Gam = zoh(A, B, H)
    grid = list(itertools.product(values, repeat=4))
    widest = None
    for kin, label in ((0, "D_E as printed (paper.kinematics = 0)"), (1, "D_E exact (paper.kinematics = 1)")):
        law = AffineLaw(kin)
        res = [(g, *evaluate(A, B, Phi, Gam, law, g)) for g in grid]
        stable = [r for r in res if r[1] < 0.0 and r[2] < 1.0]
        print(f"## {label}: affine model checked to {law.check_error:.1e}")
        print(f"{len(stable)} of {len(grid)} gain sets stable at hover "
              f"(continuous and 1 ms ZOH), grid {values}")
        best = sorted(res, key=lambda r: r[1])[: args.top]
        if kin == 0:
            widest = best[0][0]
        print("largest margins (lam_p, lam_att, k_p, k_att: max real part 1/s, ZOH radius):")
        for g, mr, rho in best:
            print(f"  {g}: {mr:+.4f}, {rho:.6f}")
        for c in args.check:
            g = tuple(float(v) for v in c.split(","))
            mr, rho = evaluate(A, B, Phi, Gam, law, g)
            print(f"set {g}: max real part {mr:+.4f} 1/s, ZOH radius {rho:.6f} -> "
                  f"{'stable' if mr < 0 and rho < 1 else 'unstable'}")
        print()
    if args.circle:
        print("## the circle with D_E as printed (EE position over 5-20 s)")
        for g in [tuple(float(v) for v in c.split(",")) for c in args.check] + [widest]:
            s = summarise_run(run_loop(LoopConfig(scenario="circle", mode=1, controller_set=_gains(0, g))))
            verdict = (f"RMSE {s['pos_rmse'] * 1e3:.2f} mm, max {s['pos_max'] * 1e3:.2f} mm"
                       if s["bounded"] else "diverged")
            print(f"  {g}: {verdict}")
    print(f"({time.perf_counter() - t0:.1f} s wall)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
