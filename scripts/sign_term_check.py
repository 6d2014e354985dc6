"""Does OF²'s signum term K₁·sgn(e + e_f) cause the wrists' limit cycle? The default OF²
trial (20 s, ω = 1 rad/s, no payload, SEA, ideal interface, and the SDK interface at 1 kHz)
with the paper's K₁ and with K₁ shrunk to 1e-9 N·m on every joint: Eq. 33, the wrists'
speeds and their limit-cycle diagnostics, side by side.

    python scripts/sign_term_check.py [--json OUT]

docs/safety.md quotes its output (the numbers there come from this script).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from of2.robot import JOINTS, PAPER_K1, VELOCITY_LIMIT
from of2tools.run.inprocess import run_inprocess
from of2tools.run.trial import TrialSpec

WRISTS = (4, 5, 6)


def run(k1: list[float], interface: str) -> dict:
    extra = {"interface": interface, "state_rate_hz": 1000.0} if interface != "ideal" else {}
    res = run_inprocess(TrialSpec(controller="of2", omega=1.0, gains={"k1": k1}, **extra))
    qd = np.abs(res.data.qdot)
    diag = res.metrics["diagnostics"]
    wrist = {}
    for j in WRISTS:
        cyc = diag["limit_cycle"][j]["error"]
        wrist[JOINTS[j]] = {"speed_p50": float(np.median(qd[:, j])), "speed_p90": float(np.quantile(qd[:, j], 0.9)),
                            "speed_max": float(qd[:, j].max()),
                            "over_limit_share": float(np.mean(qd[:, j] > VELOCITY_LIMIT[j])),
                            "cycle_hz": cyc["freq_hz"], "cycle_amplitude": cyc["amplitude"],
                            "cycle_share_varying": cyc["share_varying"], "saturation": diag["saturation"][j]}
    return {"error_norm": res.metrics["error_norm"], "wrists": wrist}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", help="write the results here")
    args = ap.parse_args()
    out = {}
    for interface in ("ideal", "baxter-sdk"):
        for label, k1 in (("paper K1", PAPER_K1.tolist()), ("K1 = 1e-9", [1e-9] * 7)):
            r = run(k1, interface)
            out[f"{interface}, {label}"] = r
            print(f"{interface:10s} {label:10s} Eq.33 {r['error_norm']:.2f}")
            for j, w in r["wrists"].items():
                print(f"   {j}: |q̇| p50 {w['speed_p50']:.2f} p90 {w['speed_p90']:.2f} max {w['speed_max']:.2f} rad/s, "
                      f"over limit {100 * w['over_limit_share']:.0f} %, cycle {w['cycle_hz']:.1f} Hz "
                      f"±{w['cycle_amplitude']:.3f} rad ({100 * w['cycle_share_varying']:.0f} %), "
                      f"saturated {100 * w['saturation']:.0f} %")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
