"""Reproduce the paper's experiment on simulated data in one command: the outage campaign (Tables 1–3) and the
RMS campaign (Table 4), each with its tables and report.

    python scripts/paper_campaign.py [--out DIR] [--scheduler tcp://host:port] [--only outages|rms] [--quiet]

Prints where the tables and reports are and how long each campaign took.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CAMPAIGNS = {"outages": ROOT / "configs" / "paper_outages.yaml", "rms": ROOT / "configs" / "paper_rms.yaml"}


def main(argv=None) -> int:
    from skinav_graph.app.campaign import run_campaign
    from skinav_graph.core.errors import SkinavError
    from skinav_graph.report.tables import tables_markdown

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", help="base folder for both campaigns (default: output.dir of each campaign file)")
    p.add_argument("--scheduler", help="Dask scheduler address; default: local processes")
    p.add_argument("--only", choices=tuple(CAMPAIGNS), help="run one of the two campaigns")
    p.add_argument("--quiet", action="store_true", help="do not print the tables")
    args = p.parse_args(argv)

    def progress(stage: str, done: float, total: float) -> None:
        print(f"\r  {stage}: {done:.0f}/{total:.0f}", end="\n" if done >= total else "", file=sys.stderr, flush=True)

    t_all = time.perf_counter()
    for key, path in CAMPAIGNS.items():
        if args.only and key != args.only:
            continue
        out = None if args.out is None else Path(args.out) / path.stem
        print(f"campaign {path.name} ...", file=sys.stderr)
        try:
            res = run_campaign(path, out_dir=out, scheduler=args.scheduler, progress=None if args.quiet else progress)
        except SkinavError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        if not args.quiet:
            print(tables_markdown(res.tables))
        print(f"{res.config.name}: {len(res.records)} cells in {res.wall_s:.1f} s")
        for name in ("tables.md", "tables.csv", "campaign_report.html", "campaign_report.md"):
            if (res.out_dir / name).exists():
                print(f"  {res.out_dir / name}")
    print(f"paper campaign: {time.perf_counter() - t_all:.1f} s in all")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
