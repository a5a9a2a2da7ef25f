"""`usv-hil`: the simulator's command line."""

from __future__ import annotations

import argparse
import sys

from onboard.schema import ConfigError


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="usv-hil", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    sim = sub.add_parser("sim", help="run a scenario in process (control tick called directly)")
    sim.add_argument("scenario", help="scenario YAML file (config/scenarios/...)")
    sim.add_argument("--out", required=True, help="output directory")
    sim.add_argument("--variant", help="run only this variant (default: all)")
    sim.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    args = parser.parse_args(argv)

    if args.command == "sim":
        from hil.sim import run_file

        try:
            run_file(args.scenario, args.out, args.variant, plots=not args.no_plots)
        except ConfigError as exc:
            print(f"usv-hil: config error: {exc}", file=sys.stderr)
            return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
