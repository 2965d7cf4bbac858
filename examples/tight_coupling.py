"""Raw GNSS, tightly coupled: simulate a giant slalom whose receiver keeps only k satellites for 15 s (a forest
section: the receiver makes no fix below 4), solve it loosely (the receiver's fixes) and tightly (each satellite's
pseudorange and Doppler with the receiver clock), and compare the horizontal error in the section.

    python examples/tight_coupling.py [k]
"""
import sys

import numpy as np

from skinav_graph.core.settings import from_mapping
from skinav_graph.problem.problem import prepare_problem
from skinav_graph.problem.settings import ModelSettings
from skinav_graph.sim import SimulationSettings, simulate
from skinav_graph.solvers.registry import run_solver


def main(k: int = 4) -> None:
    sky = {"masked_sections": [{"start_s": 15.0, "duration_s": 15.0, "keep_satellites": k,
                                "relative_to": "motion_start"}]}
    run = simulate("giant_slalom", seed=3, settings=from_mapping(
        SimulationSettings, {"raw_gnss": {}, "sky": sky, "static_duration_s": 60.0}))
    ref = run.reference
    section = (ref.t_s > run.motion_start_s + 15.0) & (ref.t_s < run.motion_start_s + 30.0)
    print(f"{len(run.gnss)} receiver fixes, {len(run.gnss_raw)} raw pseudoranges; {k} satellites kept in the section")
    for coupling in ("loose", "tight"):
        model = from_mapping(ModelSettings, {"gnss": {"coupling": coupling}, "raw_gnss": {"with_fixes": True}})
        out = run_solver("ekf_rts", prepare_problem(run, model))
        traj = out.trajectory
        err = np.hypot(*(np.interp(ref.t_s, traj.t_s, traj.pos_n[:, a]) - ref.pos_n[:, a] for a in (0, 1)))
        line = f"{coupling:5s}: horizontal error in the section max {err[section].max():.2f} m, " \
               f"RMS {np.sqrt(np.mean(err[section] ** 2)):.2f} m; verdict {out.quality.verdict}"
        if out.clock is not None:
            line += f"; clock drift {np.mean(out.clock.drift_mps):.2f} m/s"
        print(line)


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 4)
