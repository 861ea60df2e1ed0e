"""The ``arc-sitl campaign`` command line."""

from __future__ import annotations

import json
import sys
from pathlib import Path

EXAMPLE = "arc-sitl campaign vanguard-pi --flights 20 --keep-logs worst:2"


def add_args(p) -> None:
    p.add_argument("campaign", help="a campaign file (TOML), or a built-in one by name "
                                    "(vanguard-pi)")
    p.add_argument("--flights", type=int, default=None, metavar="N",
                   help="dispersed flights, each flown by every controller (default: the "
                        "file's)")
    p.add_argument("--workers", type=int, default=None, metavar="K",
                   help="worker processes of the local cluster (default: one per core)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786",
                   help="fly on this running Dask cluster instead of a local one")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output folder (default: a new folder under runs/)")
    p.add_argument("--resume", action="store_true",
                   help="complete the campaign in --out, flying only the flights it does not "
                        "have (start it if the folder has none): the same command can be "
                        "run until it succeeds")
    p.add_argument("--keep-logs", default=None, metavar="worst:K",
                   help="fly the K worst flights by each criterion again, per controller, and "
                        "keep their full logs (for arc-sitl replay --verify)")
    p.add_argument("--until", default=None, metavar="END",
                   help="end of every flight (the rocket: apogee or landing; default: the "
                        "file's, else the scenario's)")
    p.add_argument("--no-progress", dest="progress", action="store_false",
                   help="no progress bar on stderr (there is none anyway when stderr is not a "
                        "terminal, or with --json)")
    p.add_argument("--json", action="store_true", help="print campaign.json")


def run_from_args(args) -> int:
    from bridge.tools.campaign import report
    from bridge.tools.campaign.run import Options, parse_keep_logs, run
    from bridge.tools.campaign.spec import CampaignError
    from bridge.tools.progress import shown

    try:
        keep = parse_keep_logs(args.keep_logs) if args.keep_logs else 0
        rep, out = run(Options(campaign=args.campaign, flights=args.flights,
                               workers=args.workers, scheduler=args.scheduler, out=args.out,
                               resume=args.resume, keep_logs=keep, until=args.until,
                               progress=args.progress and shown(args.json)))
    except CampaignError as exc:
        print(f"arc-sitl: {exc}", file=sys.stderr)
        return 130 if type(exc).__name__ == "CampaignInterrupted" else 2
    except (ValueError, OSError) as exc:
        print(f"arc-sitl: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(rep, indent=2))
    else:
        print(report.table(rep))
        t = rep["timing"]
        if t:
            print(f"flew {t['flights_flown']} flights on {t['workers']} workers in "
                  f"{t['flying_s']:.1f} s ({t['flights_per_minute']:.0f} a minute)")
        logs = [e for e in rep["logs"] if "file" in e]
        print(f"wrote {out}/results.parquet, results.csv, campaign.json, campaign.png"
              + (f", {len(logs)} logs in logs/" if logs else ""))
    return 0
