"""Regenerate the configuration reference of the docs site (docs/reference/configuration.md) from the settings
declarations.

    python scripts/gen_config_reference.py          # rewrite docs/reference/configuration.md
    python scripts/gen_config_reference.py --check  # exit 1 if it is out of date (used by the tests)
"""
from __future__ import annotations

import importlib
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

PAGE = ROOT / "docs" / "reference" / "configuration.md"
HEADER = """# Configuration reference

Generated from the settings declarations (`python scripts/gen_config_reference.py`; a test keeps it in sync): every
key of every file the program reads, with its default, unit and meaning. Sections are in **bold**; unknown keys are
refused with the closest valid key named.
"""


def sections():
    """(title, key prefix, settings class) of every file or section the program reads. A class that moved fails here
    (ImportError, AttributeError) instead of dropping its table from the reference."""
    out = []
    for title, prefix, module, cls in (("run.yaml", "", "skinav_graph.app.config", "RunConfig"),
                                       ("simulate --settings FILE", "", "skinav_graph.sim", "SimulationSettings"),
                                       ("solve.ekf", "solve.ekf", "skinav_graph.solvers.ekf.settings", "EkfSettings"),
                                       ("solve.graph", "solve.graph", "skinav_graph.solvers.graph.settings", "GraphSettings"),
                                       ("inputs.imu.mapping (format csv)", "mapping",
                                        "skinav_graph.io.csv_imu", "CsvImuMapping"),
                                       ("inputs.mag.mapping (format csv)", "mapping",
                                        "skinav_graph.io.csv_imu", "CsvMagMapping"),
                                       ("inputs.gnss.mapping (format csv)", "mapping",
                                        "skinav_graph.io.csv_trajectory", "CsvGnssMapping"),
                                       ("inputs.reference.mapping (format csv)", "mapping",
                                        "skinav_graph.io.csv_trajectory", "CsvReferenceMapping"),
                                       ("inputs.gnss.options (format rtklib_pos)", "options",
                                        "skinav_graph.io.readers", "RtklibPosOptions"),
                                       ("inputs.gnss.options (format nmea)", "options",
                                        "skinav_graph.io.nmea", "NmeaOptions"),
                                       ("inputs.gnss.options (format ubx)", "options",
                                        "skinav_graph.io.ubx", "UbxOptions"),
                                       ("inputs.gnss.options (formats ubx_raw, rinex)", "options",
                                        "skinav_graph.io.raw_gnss_options", "RawGnssOptions"),
                                       ("campaign.yaml", "", "skinav_graph.app.campaign", "CampaignConfig"),
                                       ("day.yaml", "", "skinav_graph.app.day.config", "DayConfig"),
                                       ("simulate-day --settings FILE", "", "skinav_graph.sim.day",
                                        "DaySimulationSettings")):
        out.append((title, prefix, getattr(importlib.import_module(module), cls)))
    return out


def render() -> str:
    from skinav_graph.core.settings import describe
    parts = []
    for title, prefix, cls in sections():
        parts.append(f"## `{title}`\n\n| key | default | unit | meaning |\n|---|---|---|---|")
        for key, default, unit, doc in describe(cls, prefix):
            if default in ("section", "list"):
                parts.append(f"| **`{key}`** | *{default}* | | {doc} |")
            else:
                parts.append(f"| `{key}` | {default} | {unit} | {doc.replace('|', '/')} |")
        parts.append("")
    return "\n".join(parts)


def main() -> int:
    new = f"{HEADER}\n{render()}".rstrip() + "\n"
    old = PAGE.read_text(encoding="utf-8") if PAGE.exists() else ""
    if "--check" in sys.argv:
        if new != old:
            print(f"{PAGE.relative_to(ROOT)} is out of date: run python scripts/gen_config_reference.py")
            return 1
        return 0
    PAGE.write_text(new, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
