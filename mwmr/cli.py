"""The ``mwmr`` command line (docs/design.md §5a).

Exit status: 0 success, 2 bad input (one-line reason on stderr), 1 failure during a run.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from controller.names import OPEN_LOOP, PAPER_CONTROLLERS, parse_controller


class BadInput(Exception):
    """Bad user input; exits with status 2."""


def controller_name(text: str) -> str:
    """argparse type: a controller name (the six, OBSERVER-TRIGGER, or open-loop)."""
    return text if text == OPEN_LOOP else closed_loop_name(text)


def closed_loop_name(text: str) -> str:
    """argparse type: a closed-loop controller name (OBSERVER-TRIGGER or TRIGGER)."""
    if text == OPEN_LOOP:
        raise argparse.ArgumentTypeError(
            f"{OPEN_LOOP} plays the scenario's torques; this command needs a closed-loop "
            f"controller such as {', '.join(PAPER_CONTROLLERS)}")
    try:
        parse_controller(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _study_folder(text: str) -> Path:
    """``--out`` of a study: refused before any run if it is not a usable folder."""
    from mwmr.runfolder import check_folder

    return check_folder(Path(text))


def _scenario(args: argparse.Namespace, check: bool = True):
    """The scenario of the command line; with ``check``, refused if a run of it would not
    finish sensibly (:mod:`mwmr.budget`) unless ``--force``."""
    from mwmr.budget import check as check_budget
    from scenarios.loader import load_scenario, scenario_path

    scenario = load_scenario(scenario_path(args.scenario), args.set or [])
    if check and not args.force:
        check_budget(scenario, str(scenario.source))
    return scenario


def _params(args: argparse.Namespace, scenario):
    """The controller's model: the plant's parameters; with ``--params FILE``, the file's
    values over the nominal robot (defaults of the parameter table, geometry from the
    scenario)."""
    from mwmr.params import load_params
    from plant_fmu.reference import IDENTIFIED, RobotParams

    true = scenario.plant.robot()
    if not args.params:
        return scenario.controller_model()
    geometry = {k: v for k, v in true.values().items() if k not in IDENTIFIED}
    return load_params(Path(args.params), RobotParams().with_values(geometry))


def cmd_build_fmu(args: argparse.Namespace) -> int:
    from plant_fmu.build import build_fmu

    print(build_fmu(Path(args.out) if args.out else None, force=args.force))
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    from plant_fmu.build import fmu_path
    from plant_fmu.info import format_table, variables_table

    fmu = fmu_path()
    print(f"{fmu}\n")
    print(format_table(variables_table(fmu)))
    return 0


def cmd_settings(args: argparse.Namespace) -> int:
    from scenarios.loader import describe_settings

    print(describe_settings(_scenario(args, check=False)))
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from mwmr.master import run_scenario
    from mwmr.plots import RUN_FIGURES

    scenario = _scenario(args)
    out = Path(args.out)
    if args.bag and Path(args.bag).exists():
        raise BadInput(f"--bag {args.bag}: exists; a bag is written into a new folder")
    result = run_scenario(scenario, args.controller, out, params=_params(args, scenario),
                          progress=not args.quiet, figures=not args.no_plots,
                          max_qp_failures=args.max_qp_failures)
    if args.bag:
        from mwmr.bag import write_bag

        print(f"wrote the log as a ROS 2 bag (MCAP): {write_bag(result.log, args.bag)}")
    m = result.metrics
    figures = [out / name for name in RUN_FIGURES if (out / name).exists()]
    print(f"{args.controller} on {scenario.source}: {m['steps']} steps, "
          f"{m['triggers']} MPC solves, QP failures {m['qp_failures']}")
    print("IAE  x {x:.3f}  y {y:.3f}  phi {phi:.3f}".format(**m["iae"]))
    print("ISE  x {x:.4f}  y {y:.4f}  phi {phi:.4f}".format(**m["ise"]))
    if m["mpc_solve_ms"]["median"] is not None:
        print("MPC solve ms  median {median:.2f}  p95 {p95:.2f}  max {max:.2f}".format(
            **m["mpc_solve_ms"]))
    print(f"wall {m['wall_s']:.1f} s; wrote {out / 'log.csv'}, {out / 'metrics.json'}"
          + "".join(f", {p.name}" for p in figures))
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from mwmr.compare import compare

    scenario = _scenario(args)
    compare(scenario, _study_folder(args.out),
            controllers=args.controllers or list(PAPER_CONTROLLERS),
            params=_params(args, scenario), progress=not args.quiet, workers=args.workers)
    return 0


def cmd_montecarlo(args: argparse.Namespace) -> int:
    from mwmr.montecarlo import montecarlo

    if args.trials < 1:
        raise BadInput(f"--trials must be >= 1, got {args.trials}")
    if args.workers is not None and args.workers < 1:
        raise BadInput(f"--workers must be >= 1, got {args.workers}")
    scenario = _scenario(args)
    montecarlo(scenario, _study_folder(args.out), trials=args.trials,
               controllers=args.controllers or list(PAPER_CONTROLLERS), workers=args.workers,
               scheduler=args.scheduler, progress=not args.quiet, resume=args.resume)
    return 0


def cmd_pareto(args: argparse.Namespace) -> int:
    from mwmr.pareto import default_variants, pareto, parse_variant

    if args.points < 1:
        raise BadInput(f"--points must be >= 1, got {args.points}")
    if args.workers is not None and args.workers < 1:
        raise BadInput(f"--workers must be >= 1, got {args.workers}")
    labels = args.controllers or default_variants()
    for label in labels:
        try:
            parse_variant(label)
        except ValueError as exc:
            raise BadInput(f"--controllers: {exc}") from None
    if any(h < 1 for h in args.horizons or []):
        raise BadInput(f"--horizons: expected integers >= 1, got {args.horizons}")
    scenario = _scenario(args)
    pareto(scenario, _study_folder(args.out), labels=labels, points=args.points,
           horizons=args.horizons, iae_targets=args.iae_targets, workers=args.workers,
           scheduler=args.scheduler, progress=not args.quiet)
    return 0


def cmd_identify(args: argparse.Namespace) -> int:
    from identification.identify import format_table, identify
    from mwmr.identify import write_results

    out = Path(args.out)
    if out.suffix.lower() == ".toml":
        raise BadInput(f"--out {out}: expected the JSON report's name (e.g. {out.stem}.json); "
                       "the parameter TOML is written beside it")
    if out.is_dir():
        raise BadInput(f"--out {out}: is a folder; expected the JSON report's file name")
    fix = {}
    for item in args.fix or []:
        name, sep, value = item.partition("=")
        try:
            fix[name.strip()] = float(value)
        except ValueError:
            raise BadInput(f"--fix {item!r}: expected NAME=NUMBER, e.g. Jw=0.005") from None
        if not sep:
            raise BadInput(f"--fix {item!r}: expected NAME=NUMBER, e.g. Jw=0.005")
    columns = {}
    for item in args.column or []:
        theirs, sep, ours = item.partition("=")
        if not sep:
            raise BadInput(f"--column {item!r}: expected THEIR_NAME=OUR_NAME, e.g. t=time")
        columns[theirs] = ours
    topics = None
    if args.topics:
        from identification.bag import load_topic_map

        if not Path(args.log).is_dir():
            raise BadInput(f"--topics: {args.log} is not a ROS 2 bag folder")
        topics = load_topic_map(args.topics)
    result = identify(Path(args.log), columns=columns or None, fix=fix or None,
                      validation_log=Path(args.validation) if args.validation else None,
                      time_unit=args.time_unit, angle_unit=args.angle_unit,
                      friction=args.friction, input_hold=args.input_hold,
                      topics=topics, progress=not args.quiet)
    write_results(result, out)
    print(format_table(result))
    print(f"wrote {out} and {out.with_suffix('.toml')}")
    return 0


def cmd_export_controller(args: argparse.Namespace) -> int:
    from mwmr.cosim import write_controller_fmu

    scenario = _scenario(args, check=False)
    out = _file_out(args.out, ".fmu")
    size = write_controller_fmu(scenario, args.controller, _params(args, scenario), out)
    print(f"wrote {out} ({size / 1e3:.0f} kB): {args.controller} on {scenario.source}, "
          f"T = {scenario.simulation.step:g} s; it needs Python with mwmr installed where it runs")
    return 0


def cmd_export_system(args: argparse.Namespace) -> int:
    from mwmr.cosim import write_system
    from plant_fmu.build import fmu_path

    scenario = _scenario(args, check=False)
    out = _file_out(args.out, ".ssp")
    if args.duration is not None and not args.duration > 0:
        raise BadInput(f"--duration must be > 0, got {args.duration}")
    size = write_system(scenario, args.controller, _params(args, scenario), out, fmu_path(),
                        args.duration)
    print(f"wrote {out} ({size / 1e3:.0f} kB): plant, {args.controller} controller and "
          f"disturbance FMUs, step {scenario.simulation.step:g} s")
    return 0


def cmd_cosim(args: argparse.Namespace) -> int:
    from mwmr.cosim import run_cosim

    if args.duration is not None and not args.duration > 0:
        raise BadInput(f"--duration must be > 0, got {args.duration}")
    out = Path(args.out)
    m = run_cosim(Path(args.ssp), out, duration=args.duration, real_time=args.real_time,
                  progress=not args.quiet)
    print(f"libcosim ran {args.ssp}: {m['steps']} steps, {m['triggers']} MPC solves, "
          f"QP failures {m['qp_failures']}")
    print("IAE  x {x:.3f}  y {y:.3f}  phi {phi:.3f}".format(**m["iae"]))
    print(f"real-time factor {m['real_time_factor']:.2f}"
          + (" (paced to the wall clock)" if args.real_time else " (as fast as it goes)")
          + f"; wrote {out / 'log.csv'}, {out / 'metrics.json'}")
    return 0


def _file_out(text: str, suffix: str) -> Path:
    """``--out`` of an export: a file name ending in ``suffix`` whose folder exists."""
    out = Path(text)
    if out.suffix.lower() != suffix:
        raise BadInput(f"--out {out}: expected a file name ending in {suffix}")
    if out.is_dir():
        raise BadInput(f"--out {out}: is a folder; expected a file name ending in {suffix}")
    return out


def cmd_estimators(args: argparse.Namespace) -> int:
    from mwmr.estimators import estimator_study

    estimator_study(_scenario(args), _study_folder(args.out), progress=not args.quiet,
                    quick=args.quick, workers=args.workers)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mwmr",
        description="Observer-based hybrid event-triggered MPC for Mecanum-wheeled robots: "
        "FMI co-simulation, comparisons and system identification.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def scenario_args(p: argparse.ArgumentParser) -> None:
        p.add_argument("scenario", help="scenario TOML file, or a packaged name "
                       "(lemniscate, lemniscate_nodist, circle, excitation)")
        p.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                       help="override a scenario key (repeatable)")
        p.add_argument("--quiet", action="store_true", help="no progress bar")
        p.add_argument("--force", action="store_true",
                       help="run even what the cost estimate refuses (sub-steps, horizon, ...)")

    def workers_arg(p: argparse.ArgumentParser) -> None:
        p.add_argument("--workers", type=int, default=None,
                       help="Dask workers of a local cluster (default: CPU count; 1 = serial, "
                       "in this process)")

    p = sub.add_parser("build-fmu", help="compile the plant FMU and print its path")
    p.add_argument("--out", help="also copy the FMU to this path")
    p.add_argument("--force", action="store_true", help="rebuild even if up to date")
    p.set_defaults(func=cmd_build_fmu)

    p = sub.add_parser("info", help="list the FMU's variables with units and start values")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("settings", help="every scenario key with its value and meaning")
    p.add_argument("scenario", nargs="?", default="lemniscate",
                   help="scenario TOML file or packaged name (default lemniscate)")
    p.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                   help="override a scenario key (repeatable)")
    p.set_defaults(func=cmd_settings)

    p = sub.add_parser("run", help="co-simulate one controller on a scenario")
    scenario_args(p)
    p.add_argument("--controller", default="smo-hetmpc", type=controller_name,
                   metavar="NAME",
                   help=f"{', '.join(PAPER_CONTROLLERS)} (default smo-hetmpc), any "
                   f"OBSERVER-TRIGGER such as eso-hetmpc, or {OPEN_LOOP} (plays the "
                   "scenario's [excitation] torques)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--params", help="parameter TOML for the controller's model "
                   "(e.g. from mwmr identify)")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--bag", metavar="DIR", help="also write the log as a ROS 2 bag (MCAP) "
                   "into the new folder DIR")
    p.add_argument("--max-qp-failures", type=int, metavar="N",
                   help="fail the run (exit 1) after more than N failed MPC solves (default: "
                   "only when every solve fails)")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("compare", help="all controllers on one scenario: Table 1, Figs. 2-6")
    scenario_args(p)
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--controllers", nargs="+", type=closed_loop_name, metavar="NAME",
                   help=f"default: {' '.join(PAPER_CONTROLLERS)}")
    p.add_argument("--params", help="parameter TOML for the controllers' model")
    workers_arg(p)
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("montecarlo", help="repeated trials of eq. (36): Table 2, Fig. 7")
    scenario_args(p)
    p.add_argument("--trials", type=int, default=30, help="number of trials (default 30)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--controllers", nargs="+", type=closed_loop_name, metavar="NAME",
                   help=f"default: {' '.join(PAPER_CONTROLLERS)}")
    workers_arg(p)
    p.add_argument("--scheduler", help="address of an existing Dask scheduler")
    p.add_argument("--resume", action="store_true",
                   help="keep the finished trials of an interrupted study in --out and run "
                   "the rest (same scenario, trials and controllers)")
    p.set_defaults(func=cmd_montecarlo)

    p = sub.add_parser("pareto", help="solves against tracking per controller, over its "
                       "thresholds: pareto.csv, summary.json (fronts), pareto.png")
    scenario_args(p)
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--controllers", nargs="+", metavar="NAME",
                   help="controller names, NAME+lqr for the terminal-LQR continuation past "
                   "the horizon (default: the paper's six and their +lqr variants)")
    p.add_argument("--points", type=int, default=3,
                   help="values per swept setting (default 3)")
    p.add_argument("--horizons", type=int, nargs="+", metavar="NP",
                   help="controller.horizon values, an extra axis (default: the scenario's)")
    p.add_argument("--iae-targets", type=float, nargs="+", metavar="IAE",
                   default=[0.5, 1.0, 1.5, 2.0, 3.0, 5.0, 10.0, 20.0, 30.0],
                   help="targets of IAE x + IAE y for fewest_triggers_at")
    workers_arg(p)
    p.add_argument("--scheduler", help="address of an existing Dask scheduler")
    p.set_defaults(func=cmd_pareto)

    p = sub.add_parser("identify", help="fit m, Jz, Jw, D_theta, fc1..fc4 from a log")
    p.add_argument("log", help="CSV log with time tau1..tau4 theta1..theta4 x y phi, or a "
                   "ROS 2 bag folder (MCAP or sqlite3)")
    p.add_argument("--topics", metavar="MAP.toml", help="where a bag keeps wheels and pose "
                   "(default: the layout of mwmr run --bag)")
    p.add_argument("--out", required=True, help="result JSON (a parameter TOML is written "
                   "beside it)")
    p.add_argument("--fix", action="append", metavar="NAME=VALUE",
                   help="hold a parameter at a known value (repeatable)")
    p.add_argument("--column", action="append", metavar="THEIRS=OURS",
                   help="map a column name of the log to ours (repeatable)")
    p.add_argument("--validation", help="second log for validation (default: held-out tail)")
    p.add_argument("--time-unit", default="s", metavar="UNIT",
                   help="unit of the log's time column: s (default), ms, us")
    p.add_argument("--angle-unit", default="rad", metavar="UNIT",
                   help="unit of theta1..theta4 and phi: rad (default), deg")
    # the names of identification.friction_models.FRICTION_MODELS (not imported: --help
    # stays light)
    p.add_argument("--friction", choices=("viscous", "coulomb", "stribeck"),
                   help="force this friction model (default: the least BIC of the three)")
    p.add_argument("--input-hold", default="zoh", choices=("zoh", "foh", "cubic"),
                   help="how the logged torques act between samples: zoh held (default, "
                   "the co-simulation's and most drives'), foh linear (samples of a "
                   "continuous torque), cubic through the four nearest samples (a smooth "
                   "torque)")
    p.add_argument("--quiet", action="store_true", help="no progress bar (shown on stderr "
                   "for logs of 50000 samples or more)")
    p.set_defaults(func=cmd_identify)

    def export_args(p: argparse.ArgumentParser, suffix: str) -> None:
        p.add_argument("scenario", help="scenario TOML file, or a packaged name")
        p.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                       help="override a scenario key (repeatable)")
        p.add_argument("--controller", default="smo-hetmpc", type=closed_loop_name,
                       metavar="NAME", help="controller to export (default smo-hetmpc)")
        p.add_argument("--params", help="parameter TOML for the controller's model")
        p.add_argument("--out", required=True, help=f"the {suffix} file to write")

    p = sub.add_parser("export-controller", help="the scenario's controller as an FMI 2.0 "
                       "Co-Simulation FMU (needs Python + mwmr where it runs)")
    export_args(p, ".fmu")
    p.set_defaults(func=cmd_export_controller)

    p = sub.add_parser("export-system", help="SSP 1.0 archive: plant FMU + controller FMU + "
                       "disturbance FMU, connected, with the scenario's parameters")
    export_args(p, ".ssp")
    p.add_argument("--duration", type=float, help="stop time of the default experiment "
                   "(default: the scenario's duration)")
    p.set_defaults(func=cmd_export_system)

    p = sub.add_parser("cosim", help="run an SSP archive in libcosim: log.csv, metrics.json "
                       "as mwmr run writes them")
    p.add_argument("ssp", help="SSP archive (from mwmr export-system)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--duration", type=float, help="simulated time [s] (default: the "
                   "archive's stop time)")
    p.add_argument("--real-time", action="store_true",
                   help="pace the run to the wall clock and report the real-time factor")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_cosim)

    p = sub.add_parser("estimators", help="SMO vs ESO vs EKF study on a scenario")
    scenario_args(p)
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--quick", action="store_true", help="shorter runs (for a smoke test)")
    workers_arg(p)
    p.set_defaults(func=cmd_estimators)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``mwmr`` console command."""
    try:
        return _main(argv)
    except KeyboardInterrupt:  # also during the imports at start-up
        print("mwmr: interrupted; logs written so far are on disk", file=sys.stderr)
        return 130


def _main(argv: list[str] | None) -> int:
    args = build_parser().parse_args(argv)  # --help ends here, before any heavy import
    from fmi_system.errors import CosimError, SspError, StepRefused
    from identification.data import IdentificationError
    from mwmr.budget import BudgetError
    from mwmr.master import RunError
    from mwmr.parallel import SchedulerError
    from mwmr.params import ParamsError
    from mwmr.runfolder import OutputError
    from plant_fmu.build import BuildError, CacheError
    from scenarios.loader import ScenarioError

    try:
        return args.func(args)
    except (BadInput, ScenarioError, IdentificationError, ParamsError, OutputError,
            BudgetError, CacheError, SchedulerError, SspError, StepRefused,
            UnicodeDecodeError) as exc:
        print(f"mwmr: error: {exc}", file=sys.stderr)
        return 2
    except (RunError, BuildError, CosimError) as exc:
        print(f"mwmr: {exc}", file=sys.stderr)
        return 1
    except BrokenPipeError:  # e.g. `mwmr info | head`: the reader left; end quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except RecursionError:
        print("mwmr: error: input nested too deeply", file=sys.stderr)
        return 2
    except OSError as exc:  # a file system that refuses a write, after the run started
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"mwmr: {where}{exc.strerror or exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
