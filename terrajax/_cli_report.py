"""`terrajax report`: the main job (see terrajax/_report.py)."""

from __future__ import annotations

__all__ = ["register"]


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "report", help="end to end: fit logs, sweep, slope limits, map, sensitivities -> HTML/MD/JSON")
    p.add_argument("--log", action="append", default=None, metavar="LOG.csv",
                   help="single-wheel log (repeatable); default: the shipped synthetic log")
    p.add_argument("--soil", default=None,
                   help="soil preset or TOML: the fit's starting point, or the soil itself "
                        "when no --log is given")
    p.add_argument("--rover", default=None, help="rover preset or TOML for the map "
                   "(default: the paper's Motor-B, Config-A)")
    p.add_argument("--out", default="report", help="output folder (default: report)")
    p.set_defaults(func=cmd_report)


def cmd_report(args) -> int:
    from terrajax._report import run_report

    run_report(logs=args.log, soil=args.soil, rover=args.rover, out_dir=args.out)
    return 0
