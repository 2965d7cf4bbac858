"""Campaigns: a grid of runs × faults × GNSS outages × magnetometer on/off × solvers, each cell through the
pipeline.

The runs are simulated once (scenarios × seeds) or given as run folders; every cell loads its run, withholds the
fixes of its outage window, switches the magnetometer, solves with every solver and evaluates. Cells run in
parallel on the local cores (processes) or on a Dask distributed cluster when a scheduler address is given.
The clean runs feed the paper's Tables 1–4 (:mod:`skinav_graph.report.tables`).

Fault axis: ``faults`` names sets of simulation-setting overrides; every simulated run is simulated again once per
fault (same scenario and seed, the overrides merged over ``runs.simulation``) and solved like the clean run, the
baseline. A solver that fails on a fault run is recorded as failed (the campaign goes on); the stress table puts
every fault × solver beside the clean run.
"""
from __future__ import annotations

import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from .config import dump_yaml, load_config, yaml_mapping
from ..solvers.registry import SOLVER_NAMES
from ..core.errors import ConfigError
from .parallel import executor, run_all
from ..core.settings import from_mapping, setting, to_mapping
from ..problem.settings import ModelSettings
from .config import config_from_dict
from .pipeline import evaluate_outputs, failure_line, prepare, run_solvers, solver_settings
from ..io.outdir import staged_directory
from ..report import tables as tables_mod
from ..io.outdir import check_output_dir

CLEAN = "clean"
_FAULT_NAME = re.compile(r"[A-Za-z0-9_.\-]+")


BASE = "base"       # the runs of runs.simulation itself


@dataclass(frozen=True)
class CampaignVariant:
    name: str = setting(doc="variant name (letters, digits, '_', '-', '.'; 'base' is runs.simulation itself)")
    simulation: dict | None = setting(None, doc="simulation settings merged over runs.simulation for these runs, "
                                                "e.g. {imu_profile: consumer_mems}")
    scenarios: tuple[str, ...] = setting((), doc="its scenarios (default: runs.scenarios)")


@dataclass(frozen=True)
class CampaignRuns:
    scenarios: tuple[str, ...] = setting((), doc="simulated scenarios (giant_slalom, downhill, slalom)")
    seeds: tuple[int, ...] = setting((1,), doc="seeds; every scenario is simulated with every seed")
    simulation: dict | None = setting(None, doc="simulation settings for every simulated run (as in simulate --settings)")
    folders: tuple[str, ...] = setting((), doc="run.yaml files of existing runs, relative to the campaign file")
    variants: tuple[CampaignVariant, ...] = setting((), doc="more clean runs: the scenarios × seeds again with other "
                                                           "simulation settings (another sensor grade), each the "
                                                           "baseline of the faults simulated on it (faults[].variants)")


@dataclass(frozen=True)
class CampaignOutages:
    durations_s: tuple[float, ...] = setting((0.0, 5.0, 10.0, 15.0), unit="s",
                                             doc="outage lengths; 0 means GNSS updates throughout")
    start_after_motion_s: tuple[float, float] = setting((10.0, 15.0), unit="s",
                                                        doc="outages start this long after motion starts; runs are "
                                                            "spread evenly over the range")


@dataclass(frozen=True)
class CampaignFault:
    name: str = setting(doc="fault name (letters, digits, '_', '-', '.'; 'clean' is the baseline)")
    simulation: dict | None = setting(None, doc="simulation settings merged over runs.simulation for this fault "
                                                "(as in simulate --settings), e.g. {imu_time_offset_s: 0.02}")
    max_ratio: float | None = setting(None, doc="stress verdict: each RMS and maximum error may be at most this "
                                                "many times the clean run's (null: 1.5; a combination: the largest "
                                                "of its faults')", range=(1.0, 1.0e6))
    magnetometer: tuple[bool, ...] | None = setting(None, doc="magnetometer settings to solve this fault with "
                                                              "(default: the campaign's), e.g. [true] for a "
                                                              "magnetometer fault")
    combine: tuple[str, ...] = setting((), doc="names of faults declared before this one, injected together (their "
                                               "settings merged; lists of fault records joined), then this fault's "
                                               "own simulation over them; solved with the campaign's magnetometer "
                                               "settings unless every part is limited")
    variants: tuple[str, ...] = setting((BASE,), doc="the runs this fault is simulated on: 'base' and/or names of "
                                                    "runs.variants (each beside its own clean run)")


@dataclass(frozen=True)
class CampaignPairs:
    faults: tuple[str, ...] = setting((), doc="faults (declared in faults:) crossed pair by pair: each pair is a "
                                              "combined fault named 'a+b'")
    variants: tuple[str, ...] = setting((BASE,), doc="the runs the pairs are simulated on (as faults[].variants)")
    max_ratio: float | None = setting(None, doc="the pairs' limit (null: the larger of the two faults')",
                                      range=(1.0, 1.0e6))


@dataclass(frozen=True)
class CampaignOutput:
    dir: str = setting("campaign_out", doc="output folder, relative to the campaign file (overridden by --out)")
    report: bool = setting(True, doc="write the campaign report (HTML + Markdown)")


@dataclass(frozen=True)
class CampaignConfig:
    name: str = setting(doc="campaign name")
    runs: CampaignRuns = setting(default_factory=CampaignRuns, doc="the runs")
    faults: tuple[CampaignFault, ...] = setting((), doc="named faults, each simulated run again with its overrides, "
                                                         "crossed with outages × magnetometer × solvers beside the "
                                                         "clean run (the baseline of the stress table)")
    pairs: CampaignPairs | None = setting(None, doc="faults crossed pair by pair (combined faults 'a+b' after "
                                                    "faults:)")
    outages: CampaignOutages = setting(default_factory=CampaignOutages, doc="GNSS outage scenarios")
    magnetometer: tuple[bool, ...] = setting((False, True), doc="solve without and/or with magnetometer updates")
    solvers: tuple[str, ...] = setting(("graph_batch", "ekf_rts"), doc="solvers", choices=SOLVER_NAMES)
    solve: dict | None = setting(None, doc="solver settings sections (ekf:, graph:) as in run.yaml solve:")
    model: dict | None = setting(None, doc="overrides of the shared models, as in run.yaml model: (merged into each "
                                           "run's own)")
    rms_table_magnetometer: bool = setting(False, doc="Table 4 (RMS per run) uses the runs solved with this "
                                                      "magnetometer setting and no outage (the paper: without)")
    workers: int = setting(0, doc="parallel local worker processes; 0 = one per core", range=(0, 256))
    scheduler: str | None = setting(None, doc="Dask scheduler address (tcp://host:port) to run the grid on a cluster")
    output: CampaignOutput = setting(default_factory=CampaignOutput, doc="outputs")


def load_campaign(path: str | Path) -> CampaignConfig:
    path = Path(path)
    cfg = from_mapping(CampaignConfig, yaml_mapping(path, "the campaign file"), file=str(path))
    if not cfg.runs.scenarios and not cfg.runs.folders:
        raise ConfigError("give scenarios to simulate or run folders", key_path="runs", file=str(path))
    if not cfg.magnetometer or not cfg.solvers or not cfg.outages.durations_s:
        raise ConfigError("magnetometer, solvers and outages.durations_s need at least one entry", file=str(path))
    lo, hi = cfg.outages.start_after_motion_s
    if hi < lo:
        raise ConfigError("expected [earliest, latest]", key_path="outages.start_after_motion_s", file=str(path))
    if cfg.runs.scenarios:
        # lazy import: +763 ms of import time, paid only when this runs
        from ..sim import SCENARIOS, SimulationSettings
        # lazy import: +1.5 s of import time, paid only when this runs
        from ..sim.simulate import sensor_models
        for i, s in enumerate(cfg.runs.scenarios):
            if s not in SCENARIOS:
                raise ConfigError(f"unknown scenario {s!r}; known: {', '.join(SCENARIOS)}",
                                  key_path=f"runs.scenarios[{i}]", file=str(path))
        sensor_models(from_mapping(SimulationSettings, cfg.runs.simulation, key_path="runs.simulation", file=str(path)),
                      "runs.simulation", str(path))
    from_mapping(ModelSettings, cfg.model, key_path="model", file=str(path))
    variants = {BASE}
    for i, v in enumerate(cfg.runs.variants):
        if not _FAULT_NAME.fullmatch(v.name) or v.name in variants:
            raise ConfigError(f"expected a new name of letters, digits, '_', '-', '.' other than '{BASE}', got "
                              f"{v.name!r}", key_path=f"runs.variants[{i}].name", file=str(path))
        variants.add(v.name)
        for j, sc in enumerate(v.scenarios):
            if sc not in cfg.runs.scenarios:
                raise ConfigError(f"expected one of runs.scenarios {list(cfg.runs.scenarios)}, got {sc!r}",
                                  key_path=f"runs.variants[{i}].scenarios[{j}]", file=str(path))
    names = set()
    for i, f in enumerate(cfg.faults):
        if not _FAULT_NAME.fullmatch(f.name) or f.name == CLEAN or f.name in names:
            raise ConfigError(f"expected a new name of letters, digits, '_', '-', '.' other than '{CLEAN}', got "
                              f"{f.name!r}", key_path=f"faults[{i}].name", file=str(path))
        for j, part in enumerate(f.combine):
            if part not in names:
                raise ConfigError(f"expected the name of a fault declared before {f.name!r}, got {part!r}",
                                  key_path=f"faults[{i}].combine[{j}]", file=str(path))
        names.add(f.name)
        for j, v in enumerate(f.variants):
            if v not in variants:
                raise ConfigError(f"expected one of {sorted(variants)}, got {v!r}", key_path=f"faults[{i}].variants[{j}]",
                                  file=str(path))
        if f.magnetometer is not None and not set(f.magnetometer) <= set(cfg.magnetometer):
            raise ConfigError(f"expected a subset of the campaign's magnetometer settings {list(cfg.magnetometer)}",
                              key_path=f"faults[{i}].magnetometer", file=str(path))
        if not cfg.runs.scenarios:
            raise ConfigError("faults are simulated: give runs.scenarios", key_path=f"faults[{i}]", file=str(path))
    if cfg.pairs is not None:
        for j, name in enumerate(cfg.pairs.faults):
            if name not in names:
                raise ConfigError(f"expected the name of a fault in faults:, got {name!r}",
                                  key_path=f"pairs.faults[{j}]", file=str(path))
        for j, v in enumerate(cfg.pairs.variants):
            if v not in variants:
                raise ConfigError(f"expected one of {sorted(variants)}, got {v!r}", key_path=f"pairs.variants[{j}]",
                                  file=str(path))
    index = {f.name: i for i, f in enumerate(cfg.faults)}
    for f in expanded_faults(cfg, str(path)):
        key = f"faults[{index[f.name]}].simulation" if f.name in index else "pairs"
        for v in f.variants:
            sensor_models(from_mapping(SimulationSettings, fault_simulation(cfg, f, v), key_path=key,
                                       file=str(path)), key, str(path))
    return cfg


def combined_simulation(parts: list[dict]) -> dict:
    """The settings of faults injected together: mappings merged key by key, lists of fault records (IMU gaps,
    bursts, gross fixes) joined, any other value the later fault's."""
    out: dict = {}
    for part in parts:
        for k, v in part.items():
            old = out.get(k)
            if isinstance(v, dict) and isinstance(old, dict):
                out[k] = combined_simulation([old, v])
            elif (isinstance(v, (list, tuple)) and isinstance(old, (list, tuple))
                  and all(isinstance(x, dict) for x in list(v) + list(old))):
                out[k] = list(old) + list(v)
            else:
                out[k] = v
    return out


def expanded_faults(cfg: CampaignConfig, file: str | None = None) -> list[CampaignFault]:
    """Every fault of the campaign as plain overrides, in order: the declared ones (combinations resolved into
    their merged settings, magnetometer and limit) and then the pairs."""
    out: dict[str, CampaignFault] = {}

    def combination(name, parts, own, max_ratio, magnetometer, variants, key):
        fs = [out[p] for p in parts]
        sim = combined_simulation([f.simulation or {} for f in fs] + [own or {}])
        if magnetometer is None and all(f.magnetometer is not None for f in fs):
            # without the magnetometer a magnetometer fault is the clean run: the others' settings count
            either = set().union(*(f.magnetometer for f in fs))
            magnetometer = tuple(m for m in cfg.magnetometer if m in either)
        if max_ratio is None:
            max_ratio = max(f.max_ratio for f in fs)
        return CampaignFault(name, sim, max_ratio, magnetometer, (), variants)

    for i, f in enumerate(cfg.faults):
        if f.combine:
            out[f.name] = combination(f.name, f.combine, f.simulation, f.max_ratio, f.magnetometer, f.variants,
                                      f"faults[{i}]")
        else:
            out[f.name] = CampaignFault(f.name, f.simulation, 1.5 if f.max_ratio is None else f.max_ratio,
                                        f.magnetometer, (), f.variants)
    if cfg.pairs is not None:
        names = list(dict.fromkeys(cfg.pairs.faults))
        for a in range(len(names)):
            for b in range(a + 1, len(names)):
                name = f"{names[a]}+{names[b]}"
                if name not in out:
                    out[name] = combination(name, (names[a], names[b]), None, cfg.pairs.max_ratio, None,
                                            cfg.pairs.variants, "pairs")
    return list(out.values())


def fault_label(fault: str, variant: str) -> str:
    """The stress table's name of a fault on a run variant: the fault's own on the base runs, 'fault @variant'
    on the others."""
    return fault if variant == BASE else f"{fault} @{variant}"


def variant_simulation(cfg: CampaignConfig, variant: str = BASE) -> dict:
    """The simulation settings of the clean runs of ``variant``: its overrides merged over runs.simulation."""
    v = {x.name: x for x in cfg.runs.variants}.get(variant)
    return merged(cfg.runs.simulation or {}, (v.simulation or {}) if v is not None else {})


def fault_simulation(cfg: CampaignConfig, fault: CampaignFault, variant: str = BASE) -> dict:
    """The simulation settings of the runs of ``fault`` (on ``variant``'s runs): its overrides merged over the
    variant's and runs.simulation (nested sections key by key, lists replaced)."""
    return merged(variant_simulation(cfg, variant), fault.simulation or {})


# ---- the grid -------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Cell:
    """One solve of the grid: a run with one outage and one magnetometer setting, every solver."""

    run_label: str
    run_yaml: str
    outage_s: float
    outage_start_s: float
    magnetometer: bool
    solvers: tuple[str, ...]
    solve: dict | None
    model: dict | None = None
    fault: str = CLEAN
    max_ratio: float = 1.5
    variant: str = BASE


def grid(cfg: CampaignConfig, run_yamls: dict[str, str], fault_yamls: dict[str, dict[str, str]] | None = None,
         variant_of: dict[str, str] | None = None) -> list[Cell]:
    """Cells of the clean runs and, per run label, of its fault runs (``fault_yamls[label][fault label]``,
    :func:`fault_label`); a run's fault runs share its outage start; ``variant_of`` names each label's run
    variant (default: the base runs)."""
    lo, hi = cfg.outages.start_after_motion_s
    faults = expanded_faults(cfg)
    ratios = {f.name: f.max_ratio for f in faults}
    mags = {f.name: f.magnetometer for f in faults if f.magnetometer is not None}
    cells = []
    labels = list(run_yamls)
    for i, label in enumerate(labels):
        start = lo if len(labels) == 1 else lo + (hi - lo) * i / (len(labels) - 1)
        variant = (variant_of or {}).get(label, BASE)
        variants = [(CLEAN, run_yamls[label])] + list((fault_yamls or {}).get(label, {}).items())
        for fault, yml in variants:
            name = fault.split(" @")[0]
            for dur in cfg.outages.durations_s:
                for mag in mags.get(name, cfg.magnetometer):
                    cells.append(Cell(label, yml, float(dur), float(start), bool(mag), cfg.solvers, cfg.solve,
                                      cfg.model, fault, ratios.get(name, 1.0), variant))
    return cells


_failure = failure_line


def merged(base: dict, over: dict) -> dict:
    """``base`` with ``over`` merged in, nested mappings key by key."""
    out = dict(base)
    for k, v in over.items():
        out[k] = merged(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def solve_cell(cell: Cell) -> dict:
    """Run one cell (in a worker process or on a Dask worker). Returns a plain-data record.

    On a fault run a failing load or solver is recorded in ``failed`` ({solver: message}) and the cell goes on
    (the stress campaign measures exactly that); on the clean run it raises."""
    # lazy import: +13 ms of import time, paid only when this runs
    from .loader import load_run
    t0 = time.perf_counter()
    tolerant = cell.fault != CLEAN
    record = {"run": cell.run_label, "fault": cell.fault, "variant": cell.variant, "max_ratio": cell.max_ratio,
              "outage_s": cell.outage_s,
              "outage_start_s": cell.outage_start_s, "magnetometer": cell.magnetometer, "solutions": {}, "final": {},
              "timings_s": {}, "failed": {}, "quality": {}}
    cfg = load_config(cell.run_yaml)
    outages = ()
    if cell.outage_s > 0:
        outages = (dict(start_s=cell.outage_start_s, duration_s=cell.outage_s, relative_to="motion_start"),)
    data = to_mapping(cfg)
    data["scenario"] = {"outages": list(outages), "use_magnetometer": cell.magnetometer}
    data["solve"] = {"solvers": list(cell.solvers), **(cell.solve or {})}
    data["model"] = merged(data.get("model") or {}, cell.model or {})
    cfg = config_from_dict(data, file=cell.run_yaml)
    settings = {n: solver_settings(cfg, n, cell.run_yaml) for n in cell.solvers}
    try:
        run = load_run(cfg, cell.run_yaml)
        if cell.magnetometer and run.mag is None:
            raise ConfigError("this run has no magnetometer, so it cannot be solved with magnetometer updates",
                              key_path="magnetometer", file=cell.run_yaml)
        problem = prepare(run, cfg)
        run = problem.run
    except Exception as err:      # noqa: BLE001 - a fault run the loader refuses is a result of the stress test
        if not tolerant:
            raise
        record["failed"] = {solver: _failure(err) for solver in cell.solvers}
        record["wall_s"] = time.perf_counter() - t0
        return record
    for solver in cell.solvers:
        try:
            outputs = run_solvers(problem, (solver,), settings)
            metrics = evaluate_outputs(run, outputs, cfg)
        except Exception as err:  # noqa: BLE001 - one solver failing on a fault run must not stop the others
            if not tolerant:
                raise
            record["failed"][solver] = _failure(err)
            continue
        if not metrics:
            raise ConfigError("a campaign needs runs with a reference trajectory (inputs.reference)",
                              file=cell.run_yaml)
        record["solutions"].update(metrics)
        record["final"][solver] = outputs[solver].final
        record["timings_s"][solver] = outputs[solver].timings_s
        q = outputs[solver].quality
        record["quality"][solver] = None if q is None else {"verdict": q.verdict, "line": q.line()}
    record["wall_s"] = time.perf_counter() - t0
    return record


def _simulate_to_folder(scenario: str, seed: int, simulation: dict | None, folder: str) -> str:
    # lazy import: +13 ms of import time, paid only when this runs
    from .loader import write_run_folder
    # lazy import: +1.5 s of import time, paid only when this runs
    from ..sim import SimulationSettings, simulate
    settings = from_mapping(SimulationSettings, simulation, key_path="runs.simulation")
    return str(write_run_folder(folder, simulate(scenario, seed=seed, settings=settings)))


def _executor(cfg: CampaignConfig, scheduler: str | None):
    """(submit, as_completed, close) for local processes or a Dask cluster (:mod:`skinav_graph.app.parallel`)."""
    return executor(cfg.workers, scheduler if scheduler is not None else cfg.scheduler)


@dataclass(frozen=True)
class CampaignResult:
    config: CampaignConfig
    records: list[dict]
    tables: dict
    out_dir: Path
    wall_s: float


def run_campaign(path: str | Path, *, out_dir: str | Path | None = None, scheduler: str | None = None,
                 progress: Callable[[str, float, float], None] | None = None) -> CampaignResult:
    """The ``campaign`` command as a library call: simulate, solve the grid, write tables (and the report)."""
    path = Path(path)
    cfg = load_campaign(path)
    base = path.resolve().parent
    out = Path(out_dir) if out_dir is not None else base / cfg.output.dir
    inputs = [path] + [Path(f) if Path(f).is_absolute() else base / f for f in cfg.runs.folders]
    check_output_dir(out, inputs=inputs, command="campaign")        # before any work
    t0 = time.perf_counter()
    submit, completed, close = _executor(cfg, scheduler)
    try:
        with staged_directory(out, command="campaign") as stage:
            run_yamls: dict[str, str] = {}
            fault_yamls: dict[str, dict[str, str]] = {}
            faults = expanded_faults(cfg, str(path))
            scen = {BASE: cfg.runs.scenarios} | {v.name: v.scenarios or cfg.runs.scenarios for v in cfg.runs.variants}
            if cfg.runs.scenarios:
                # the runs live in the final folder; workers write them there via the stage, whose path we pass:
                # runs/<label>/ (clean) and runs/<fault>/<label>/; a variant's labels end in _<variant>
                label = lambda s, seed, v: f"{s}_seed{seed}" + ("" if v == BASE else f"_{v}")
                jobs = [(s, seed, v, None, variant_simulation(cfg, v)) for v in scen for s in scen[v]
                        for seed in cfg.runs.seeds]
                jobs += [(s, seed, v, f.name, fault_simulation(cfg, f, v)) for f in faults for v in f.variants
                         for s in scen[v] for seed in cfg.runs.seeds]
                items = [(s, seed, sim, str(stage / "runs" / (fault or "") / label(s, seed, v)))
                         for s, seed, v, fault, sim in jobs]
                paths = run_all(submit, completed, _simulate_to_folder, items, "simulating runs", progress)
                for (s, seed, v, fault, _), p in zip(jobs, paths):
                    if fault is None:
                        run_yamls[label(s, seed, v)] = p
                    else:
                        fault_yamls.setdefault(label(s, seed, v), {})[fault_label(fault, v)] = p
                variant_of = {label(s, seed, v): v for s, seed, v, _, _ in jobs}
            for f in cfg.runs.folders:
                p = Path(f) if Path(f).is_absolute() else base / f
                if not p.exists():
                    raise ConfigError(f"run file {p} not found", key_path="runs.folders", file=str(path))
                run_yamls[p.parent.name if p.name == "run.yaml" else p.stem] = str(p)
            cells = grid(cfg, run_yamls, fault_yamls, variant_of if cfg.runs.scenarios else None)
            records = run_all(submit, completed, solve_cell, [(c,) for c in cells], "solving the grid", progress)
            for r in records:     # messages name the files where they will be, not in the stage
                r["failed"] = {k: v.replace(str(stage), str(out)) for k, v in r.get("failed", {}).items()}
            # the paper's tables: the base runs (variants are other sensor grades, baselines of their faults)
            base_records = [r for r in records if r.get("variant", BASE) == BASE]
            tables = tables_mod.campaign_tables(base_records, rms_magnetometer=cfg.rms_table_magnetometer)
            if cfg.faults:
                labels = [fault_label(f.name, v) for f in faults for v in f.variants]
                tables["stress"] = tables_mod.stress_table(records, labels)
            wall = time.perf_counter() - t0
            tables_mod.write_campaign_tables(stage, cfg.name, tables, records, wall_s=wall)
            (stage / "config_resolved.yaml").write_text(
                "# skinav_graph: campaign configuration as resolved for this output\n" + dump_yaml(to_mapping(cfg)),
                encoding="utf-8")
            if cfg.output.report:
                # lazy import: +348 ms of import time, paid only when this runs
                from ..report import campaign_report
                campaign_report.write_campaign_report(stage, cfg, records, tables, wall_s=wall)
    finally:
        close()
    return CampaignResult(cfg, records, tables, out, time.perf_counter() - t0)


__all__ = ["CampaignConfig", "CampaignFault", "CampaignPairs", "CampaignVariant", "load_campaign", "grid",
           "solve_cell", "run_campaign", "Cell", "fault_simulation", "variant_simulation", "combined_simulation",
           "expanded_faults", "fault_label", "CLEAN", "BASE"]
