"""Use a Problem and a solver from Python: change the model (the magnetometer off, a GNSS outage), solve with
iSAM2, and read the quality verdict, the estimated calibration and the reported σ.

    python examples/problem_and_solver.py
"""
import dataclasses

import numpy as np

from skinav_graph.core.settings import from_mapping
from skinav_graph.data.samples import OutageWindow, apply_outages
from skinav_graph.problem.problem import prepare_problem
from skinav_graph.problem.settings import ModelSettings
from skinav_graph.sim import SimulationSettings, simulate
from skinav_graph.solvers.registry import run_solver


def main() -> None:
    run = simulate("downhill", seed=4, settings=from_mapping(SimulationSettings, {"static_duration_s": 60.0}))
    # a 10 s GNSS outage 15 s after the start: the fixes inside are withheld from the solver
    window = (OutageWindow(run.motion_start_s + 15.0, run.motion_start_s + 25.0),)
    kept, withheld = apply_outages(run.gnss, window)
    run = dataclasses.replace(run, gnss=kept, gnss_withheld=withheld, outages=window,
                              mag=None, mag_model=None, mag_calibration=None)     # and no magnetometer
    settings = from_mapping(ModelSettings, {"gnss": {"gate_probability": 0.999}})
    problem = prepare_problem(run, settings)
    out = run_solver("graph_isam2", problem)
    traj = out.trajectory
    print(f"verdict: {out.quality.verdict} ({out.quality.line()})")
    print(f"alignment: {out.stats.alignment_method}, heading from {out.stats.heading_source}")
    inside = (traj.t_s > run.motion_start_s + 15.0) & (traj.t_s < run.motion_start_s + 25.0)
    sig = np.sqrt(traj.cov_nav[inside][:, [0, 1], [0, 1]])
    print(f"σ of N/E inside the outage grows to {sig[:, 0].max():.2f} / {sig[:, 1].max():.2f} m")
    counts = out.measurement_counts()
    print("measurements used/rejected: " + ", ".join(f"{k} {v['used']}/{v['rejected']}" for k, v in counts.items()))


if __name__ == "__main__":
    main()
