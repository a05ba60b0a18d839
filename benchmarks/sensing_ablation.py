"""What limits the tracking with ``--sensors lab``, through the FMUs under the kit's master, on
``circle`` (docs/sensing.md, "What limits the lab preset"). Two tables:

- each noise source of the lab preset removed in turn, in the sensors and in the estimator's
  model of them alike: the EE position RMSE and max over the window;
- the estimator told a larger accelerometer noise than the sensors make (a filter that trusts
  the motion capture more), the sensors unchanged: the EE errors, the estimate's errors and the
  filter's consistency in the loop (the mean NEES of its nine position, velocity and attitude
  error states, 9 for a consistent filter).

    python benchmarks/sensing_ablation.py [--dist dist] [--fmus native] [--scenario circle]
"""
from __future__ import annotations

import argparse

from sensing_results import run_case  # this folder's (a benchmark runs as a script of it)

from uavarm.cosim.cli import fmu_folder


def both(name: str, value) -> list[str]:
    """``--set`` items for a parameter the sensors and the estimator share."""
    return [f"sensors.{name}={value}", f"estimator.{name}={value}"]


CASES = {
    "lab": [],
    "no gyro noise": both("imu.gyro.noise_density", 0) + both("imu.gyro.random_walk", 0) + both("imu.gyro.bias0", 0),
    "no accelerometer noise": both("imu.acc.noise_density", 0) + both("imu.acc.random_walk", 0)
    + both("imu.acc.bias0", 0),
    "no motion-capture noise": both("mocap.sigma_p", 1e-9) + both("mocap.sigma_att", 1e-9),
    "no encoder quantization": both("enc.cpr", 0),
}

# The estimator's accelerometer noise density, as multiples of the one the sensors make.
TUNING_FACTORS = (1.0, 3.0, 10.0, 25.0, 50.0)
TUNED = "imu.acc.noise_density"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dist", default="dist")
    ap.add_argument("--fmus", default="native", help="native (default), fmi3, or a folder")
    ap.add_argument("--scenario", default="circle")
    args = ap.parse_args(argv)
    dist = fmu_folder(args.dist, args.fmus)
    print(f"| {args.scenario}, lab with | EE RMSE [mm] | EE max [mm] |\n|---|---|---|")
    for name, sets in CASES.items():
        m = run_case(dist, args.scenario, "lab", overrides=sets)
        if "pos_rmse" not in m:
            print(f"| {name} | {m['error']} | |")
            continue
        print(f"| {name} | {m['pos_rmse'] * 1e3:.3f} | {m['pos_max'] * 1e3:.3f} |", flush=True)

    from uavarm.core.paramtools import get_param
    from uavarm.core.sensors import SensorParams

    made = float(get_param(SensorParams(), TUNED))
    print(f"\n| {args.scenario}, lab; estimator `{TUNED}` | EE RMSE [mm] | EE max [mm] | estimate p RMSE [mm] "
          "| v RMSE [mm/s] | attitude RMSE [mrad] | NEES (9) |\n|---|---|---|---|---|---|---|")
    for factor in TUNING_FACTORS:
        m = run_case(dist, args.scenario, "lab", overrides=[f"estimator.{TUNED}={factor * made:g}"])
        label = f"{factor:g} x the sensors' ({factor * made:g})"
        if "estimate" not in m:
            print(f"| {label} | {m['error']} | | | | | |")
            continue
        e = m["estimate"]
        print(f"| {label} | {m['pos_rmse'] * 1e3:.3f} | {m['pos_max'] * 1e3:.3f} | {e['p_rmse'] * 1e3:.3f} | "
              f"{e['v_rmse'] * 1e3:.2f} | {e['att_rmse'] * 1e3:.3f} | {e['nees']:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
