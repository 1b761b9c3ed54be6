"""The ``tlw`` command line: each subcommand parses its arguments and calls one public function.

Exit status: 0 success, 2 bad usage or bad input (one line on stderr, no traceback),
130 interrupted (Ctrl-C), 143 terminated (SIGTERM), 141 when the reader of stdout went away
(``tlw ... | head``: quietly, as other unix tools). ``--json`` puts one machine-readable JSON
object on stdout.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import signal
import sys
from pathlib import Path

from tlw import __version__
from tlw.plant.errors import TlwError

__all__ = ["main", "build_parser"]

EXAMPLES = """examples:
  tlw kinematics --stroke 2.0 --stroke-rate 0.29 --json
  tlw fig3 --out out/fig3
  tlw fig56 --out out/fig56
  tlw simulate --signal prbs --duration 10 --seed 1 --out run.csv
  tlw linearise --stroke 2.0 --command 1.0 --json
  tlw identify data/prbs_payload0kg.csv --model arx --order 4,4,1 --out model.json
  tlw design --controller deadbeat --out design_out
  tlw design --controller all --model model.json --out design_out
  tlw report --controllers pi,lqr,mpc --out report_out
  tlw export --controller pi --format c --out pi_c
  tlw export --plant --format fmu --out plant.fmu
  tlw pipeline --out out
"""


class UsageError(TlwError):
    """A bad argument or input: reported in one line, exit status 2."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where Ctrl-C would be so that the same clean-up runs."""


def _raise_terminated(signum, frame):
    raise Terminated()


def _one_line(text: str) -> str:
    """A message of several lines joined into one (the CLI prints one line per error)."""
    parts = [line.strip() for line in str(text).splitlines() if line.strip()]
    return "; ".join(parts) if parts else type(text).__name__


def _check_out_file(option: str, path: str, suffixes: tuple[str, ...], what: str) -> None:
    """An output file must end in what is written to it (derived files go beside it)."""
    p = Path(path)
    if p.suffix.lower() not in suffixes:
        raise UsageError(f"{option}: expected a {what} file name ending in {' or '.join(suffixes)}, "
                         f"got {path!r}")
    if p.is_dir():
        raise UsageError(f"{option}: cannot write {path!r}: it is a directory")
    _check_out_dir(option, str(p.parent) if str(p.parent) else ".", parent_of=path)


def _check_out_dir(option: str, path: str, parent_of: str | None = None) -> None:
    """Refuse an output directory that is a file or cannot be created, before any work."""
    p = Path(path)
    here = p
    while not here.exists() and here != here.parent:
        here = here.parent
    what = f"{parent_of!r}" if parent_of else f"{path!r}"
    if here.exists() and not here.is_dir():
        raise UsageError(f"{option}: cannot write {what}: {here} is a file, not a directory")
    if here.exists() and not os.access(here, os.W_OK | os.X_OK):
        raise UsageError(f"{option}: cannot write {what}: directory {here} is not writable")


def _add_params(p: argparse.ArgumentParser) -> None:
    p.add_argument("--params", metavar="FILE", help="parameter file (TOML); default: the paper's set")


def _add_out(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--out", required=True, metavar="PATH", help=what)
    p.add_argument("--force", action="store_true", help="overwrite existing output files")


def _add_plant_fmu(p: argparse.ArgumentParser) -> None:
    p.add_argument("--plant-fmu", metavar="FILE",
                   help="run the closed loops on this FMI 2.0 FMU (co-simulation, or model exchange "
                        "integrated by CVode) instead of the built-in plant")
    p.add_argument("--fmu-map", metavar="TOML",
                   help="workbench signals and parameters -> the FMU's variables (default: the names of tlw's own FMU)")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``tlw`` and its subcommands."""
    parser = argparse.ArgumentParser(
        prog="tlw", formatter_class=argparse.RawDescriptionHelpFormatter, epilog=EXAMPLES,
        description="System identification and control design for electrohydraulic positioning "
                    "systems: the planar two-link manipulator of 'Position modelling of planar two-link manipulator with electrohydraulic control system'.")
    parser.add_argument("--version", action="version", version=f"tlw {__version__}")
    sub = parser.add_subparsers(dest="subcommand", required=True, metavar="COMMAND")

    p = sub.add_parser("kinematics", help="positions, velocities, accelerations of B and D (eqs 1-22)")
    p.add_argument("--stroke", type=float, required=True, metavar="S", help="stroke S_AB [m]")
    p.add_argument("--stroke-rate", type=float, default=0.0, metavar="V", help="dS_AB/dt [m/s]")
    p.add_argument("--stroke-accel", type=float, default=0.0, metavar="A", help="d2S_AB/dt2 [m/s^2]")
    _add_params(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")

    p = sub.add_parser("fig3", help="reproduce Fig. 3: r_D, v_D, a_D against alpha1 (plot, CSV, JSON)")
    _add_out(p, "output directory")
    _add_params(p)
    p.add_argument("--json", action="store_true")

    p = sub.add_parser("fig56", help="reproduce Figs. 5-6: response to a valve-voltage step")
    _add_out(p, "output directory")
    _add_params(p)
    p.add_argument("--command", type=float, default=10.0, metavar="U", help="step height [V] (default 10)")
    p.add_argument("--json", action="store_true")

    p = sub.add_parser("simulate", help="simulate a stand experiment and write stand data and a plot")
    p.add_argument("--signal", required=True, help="step, multisine, prbs or aprbs")
    p.add_argument("--duration", type=float, required=True, metavar="T", help="duration [s]")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="seed of the signal and the noise")
    _add_out(p, "stand-data CSV to write (the plot goes beside it, .png)")
    _add_params(p)
    p.add_argument("--load-mass", type=float, metavar="M", help="payload at the end point D [kg]")
    p.add_argument("--amplitude", type=float, metavar="U", help="signal amplitude [V] (step, multisine, prbs)")
    p.add_argument("--offset", type=float, metavar="U", help="command offset [V]")
    p.add_argument("--initial-stroke", type=float, metavar="S", help="starting stroke [m] (default mid-stroke)")
    p.add_argument("--sample-rate", type=float, metavar="HZ", help="sample rate [Hz] (default: the stand's)")
    p.add_argument("--no-noise", action="store_true", help="record the noise-free, unquantised truth")
    p.add_argument("--json", action="store_true")

    p = sub.add_parser("experiment", help="simulate a small-signal experiment for control (sliding about a constant speed, or held in closed loop)")
    p.add_argument("--kind", choices=("sliding", "held"), default="sliding",
                   help="sliding: open loop about a constant speed (default); held: the stand's position loop holds a creeping set point")
    p.add_argument("--excitation-at", choices=("command", "reference"), default="command",
                   help="held: where the multisine is added (default command)")
    p.add_argument("--creep", type=float, default=0.012, metavar="V",
                   help="held: rate of the creeping set point [m/s] (default 0.012; 0 holds it still, stick-slip)")
    p.add_argument("--kp", type=float, metavar="K", help="held: the loop's gain [V/m] (default: gain margin 4 at the centred valve)")
    p.add_argument("--direction", choices=("extend", "retract"), default="extend",
                   help="direction the biased valve drives the piston (default extend)")
    p.add_argument("--bias-excess", type=float, default=0.1, metavar="U",
                   help="bias beyond the dead zone [V] (default 0.1)")
    p.add_argument("--amplitude", type=float, metavar="U",
                   help="multisine peak on top of the bias [V] (default 0.01); held: [V] on the command (default 0.005) or [m] on the reference (0.003)")
    p.add_argument("--period", type=float, default=4.0, metavar="T",
                   help="multisine period [s], the frequency resolution's inverse (default 4)")
    p.add_argument("--periods", type=int, default=3, metavar="N", help="recorded periods (default 3)")
    p.add_argument("--band", metavar="F1,F2", help="multisine band [Hz] (default 0.25,20; held 0.25,10)")
    p.add_argument("--stroke", type=float, metavar="S", help="operating stroke the record is centred on [m]")
    p.add_argument("--load-mass", type=float, metavar="M", help="payload at the end point D [kg]")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="seed of the multisine phases and the noise")
    p.add_argument("--no-noise", action="store_true", help="record the noise-free, unquantised truth")
    _add_out(p, "stand-data CSV to write (the plot goes beside it, .png)")
    _add_params(p)
    p.add_argument("--json", action="store_true")

    p = sub.add_parser("linearise", help="linearise about an operating point (state space, transfer function)")
    p.add_argument("--stroke", type=float, required=True, metavar="S", help="stroke [m]")
    p.add_argument("--command", type=float, default=0.0, metavar="U", help="held valve command [V]")
    p.add_argument("--load-mass", type=float, metavar="M", help="payload at D [kg]")
    _add_params(p)
    p.add_argument("--json", action="store_true")

    p = sub.add_parser("identify", help="fit a model to stand data, validate it, write the model file")
    p.add_argument("files", nargs="+", metavar="FILE", help="stand-data CSV (or foreign files with --mapping)")
    p.add_argument("--model", required=True, metavar="KIND", help="arx, oe, tf, ss, frf or greybox")
    p.add_argument("--order", metavar="N,..", help="arx: na,nb,nk; oe: nb,nf,nk; tf/frf: poles,zeros; ss: n")
    p.add_argument("--validation", nargs="+", metavar="FILE", help="validation files (default: split each file)")
    p.add_argument("--split", type=float, default=0.7, metavar="F", help="estimation fraction (default 0.7)")
    p.add_argument("--inputs", default="command_V", help="input columns, comma-separated")
    p.add_argument("--outputs", default="stroke_m", help="output columns, comma-separated")
    p.add_argument("--integrator", action="store_true", help="oe/tf/frf: fix a pole at s = 0 (z = 1)")
    p.add_argument("--delay", type=_delay_option, default=0.0, metavar="T",
                   help="tf/frf: input delay [s] (default 0), or 'auto' to estimate the dead time from the data")
    p.add_argument("--feedthrough", action=argparse.BooleanOptionalAction, default=True,
                   help="ss: estimate a direct term D (default yes; --no-feedthrough for a strictly proper model)")
    p.add_argument("--hold", action="store_true",
                   help="one model per sliding record, extrapolated to the centred valve (two or more openings per direction)")
    p.add_argument("--closed-loop", nargs="?", const="two-stage", choices=("two-stage", "direct"), metavar="METHOD",
                   help="closed-loop records (tlw experiment --kind held): the two-stage method (default) or the direct one; with --hold, one model per record extrapolated to the centred valve")
    p.add_argument("--decimate", type=int, default=1, metavar="N", help="keep every N-th sample after a zero-phase low-pass")
    p.add_argument("--mapping", metavar="TOML", help="column mapping for foreign files")
    p.add_argument("--free", metavar="NAMES", help="greybox: parameters to estimate, comma-separated")
    p.add_argument("--max-evaluations", type=int, default=60, metavar="N",
                   help="greybox: residual evaluations per start and horizon stage (default 60)")
    p.add_argument("--starts", type=int, default=1, metavar="N",
                   help="greybox: starts, the first at the parameter file's values (default 1)")
    _add_params(p)
    _add_out(p, "model file to write (JSON); plots go beside it")
    p.add_argument("--json", action="store_true")

    p = sub.add_parser("design", help="design controllers, run them on the nonlinear plant, sweep the load")
    p.add_argument("--controller", required=True, metavar="NAME",
                   help="pi, pid, statefb, lqr, deadbeat, mpc, adaptive, fuzzy, sequence, gainsched or all")
    p.add_argument("--model", metavar="FILE", help="identified model file (default: the plant's linearisation)")
    _add_params(p)
    p.add_argument("--sample-time", type=float, metavar="T", help="controller sample time [s] (default: the stand's)")
    p.add_argument("--out", default="design_out", metavar="DIR", help="output directory (default design_out)")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    p.add_argument("--workers", type=int, metavar="N",
                   help="local processes for several designs (default: all cores)")
    p.add_argument("--accept-model-risk", action="store_true",
                   help="design from a model the model gate refuses (unstable, poor fit, feedthrough, unsupported resonance); the risk is printed")
    p.add_argument("--no-gate", dest="gate", action="store_false",
                   help="exit 0 even when a design fails its verification (the verdicts are still printed)")
    _add_plant_fmu(p)
    p.add_argument("--json", action="store_true")

    p = sub.add_parser("report", help="robustness study and HTML report; exit 1 if the specification fails")
    p.add_argument("--study", metavar="TOML", help="study definition (controllers, ranges, grid, Monte Carlo, seed)")
    p.add_argument("--spec", metavar="TOML", help="specification of limits (default: the bundled paper-task spec)")
    p.add_argument("--controllers", metavar="NAMES", help="comma-separated controllers (overrides the study's)")
    p.add_argument("--model", metavar="FILE", help="model file to design from and draw parameters from")
    p.add_argument("--montecarlo", type=int, metavar="N", help="number of Monte-Carlo scenarios")
    _add_params(p)
    p.add_argument("--workdir", metavar="DIR", help="per-run results, kept for resuming (default OUT/runs)")
    p.add_argument("--workers", type=int, metavar="N", help="local worker processes (default: all cores)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="run on a Dask distributed cluster")
    p.add_argument("--out", default="report_out", metavar="DIR", help="output directory (default report_out)")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    _add_plant_fmu(p)
    p.add_argument("--json", action="store_true")

    p = sub.add_parser("export", help="a designed controller as dependency-free C99, or the plant as an FMI 2.0 FMU")
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--controller", metavar="NAME",
                      help="pi, pid, statefb, lqr, deadbeat, sequence or mpc (--format c)")
    what.add_argument("--plant", action="store_true", help="the nonlinear plant (--format fmu)")
    p.add_argument("--format", dest="export_format", choices=["c", "fmu"], required=True,
                   help="c: a header and source for the real-time target; fmu: FMI 2.0 co-simulation")
    p.add_argument("--model", metavar="FILE", help="model file to design from (default: the plant's linearisation)")
    _add_params(p)
    p.add_argument("--sample-time", type=float, metavar="T", help="controller sample time [s] (default: the stand's)")
    p.add_argument("--precision", choices=["double", "float"], default="double",
                   help="real type of the generated C (default double; float's error is stated in the header)")
    p.add_argument("--accept-model-risk", action="store_true", help="export from a model the model gate refuses")
    _add_out(p, "output directory (C) or .fmu file (FMU)")
    p.add_argument("--json", action="store_true")

    p = sub.add_parser("examples", help="regenerate the bundled example experiments (data/)")
    _add_out(p, "output directory (data/)")
    _add_params(p)

    p = sub.add_parser("pipeline", help="the main job end to end on the bundled default")
    _add_out(p, "output directory")
    _add_params(p)
    p.add_argument("--json", action="store_true")
    return parser


def _delay_option(text: str):
    """--delay: seconds, or "auto"."""
    if text == "auto":
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a delay in seconds or 'auto', got {text!r}") from None


def _finite(name: str, value: float | None) -> None:
    if value is not None and not math.isfinite(value):
        raise UsageError(f"{name}: expected a finite number, got {value}")


def _params(args):
    from tlw.plant.params import load_params
    params = load_params(args.params)
    if getattr(args, "load_mass", None) is not None:
        params = params.with_load(payload_kg=args.load_mass)
    return params


def _check_command(command_V: float, params) -> None:
    limit = params.valve.command_max_V
    if not -limit <= command_V <= limit:
        raise UsageError(f"--command: expected a valve command within +-{limit:g} V (the "
                         f"parameter set's valve.command_max_V), got {command_V:g}")


def _emit(args, payload: dict, text: str) -> None:
    if getattr(args, "json", False):
        from tlw.plant.jsonio import dumps
        sys.stdout.write(dumps(payload, seed=getattr(args, "seed", None)) + "\n")
    else:
        print(text)


def _cmd_kinematics(args) -> None:
    from tlw.plant.kinematic_equations import scalar_kinematics, with_units
    for name in ("stroke", "stroke_rate", "stroke_accel"):
        _finite("--" + name.replace("_", "-"), getattr(args, name))
    geometry = _params(args).geometry
    if not geometry.stroke_min_m <= args.stroke <= geometry.stroke_max_m:
        raise UsageError(f"--stroke: expected a stroke in [{geometry.stroke_min_m:g}, "
                         f"{geometry.stroke_max_m:g}] m (the cylinder's range), got {args.stroke:g}")
    data = with_units(scalar_kinematics(geometry, args.stroke, args.stroke_rate, args.stroke_accel))
    _emit(args, data, "\n".join(f"{key:>10s} = {value:.9g}" for key, value in data.items()))


def _cmd_fig3(args) -> None:
    from tlw.plant.outputs import write_fig3
    summary = write_fig3(_params(args), Path(args.out), force=args.force)
    _emit(args, summary, f"Fig. 3 written to {args.out}: {', '.join(summary['files'])}")


def _cmd_fig56(args) -> None:
    from tlw.plant.outputs import write_fig56
    _finite("--command", args.command)
    params = _params(args)
    _check_command(args.command, params)
    summary = write_fig56(params, Path(args.out), command_V=args.command, force=args.force)
    lines = [f"Figs. 5-6 written to {args.out}: {', '.join(summary['files'])}"]
    lines += [f"  {k} = {v:.6g}" for k, v in summary["figures"].items()]
    _emit(args, summary, "\n".join(lines))


def _cmd_simulate(args) -> None:
    from tlw.plant.outputs import write_experiment
    for name in ("duration", "load_mass", "amplitude", "offset", "initial_stroke", "sample_rate"):
        _finite("--" + name.replace("_", "-"), getattr(args, name))
    params = _params(args)
    overrides = {}
    if args.amplitude is not None:
        if args.signal == "aprbs":
            raise UsageError("--amplitude: aprbs has a range of amplitudes; use a parameter of its own")
        overrides["amplitude_V"] = args.amplitude
    if args.offset is not None:
        overrides["offset_V"] = args.offset
    summary = write_experiment(params, args.signal, args.duration, Path(args.out), seed=args.seed,
                               initial_stroke_m=args.initial_stroke, sample_rate_Hz=args.sample_rate,
                               noise=not args.no_noise, force=args.force, **overrides)
    _emit(args, summary, f"{summary['samples']} samples of {args.signal} written to {summary['files'][0]} "
                         f"(plot {summary['files'][1]}); stroke {summary['stroke_min_m']:.4f}.."
                         f"{summary['stroke_max_m']:.4f} m")


def _cmd_experiment(args) -> None:
    from tlw.plant.outputs import write_sliding_experiment
    from tlw.plant.small_signal import SlidingSettings
    for name in ("bias_excess", "amplitude", "period", "stroke", "load_mass", "creep", "kp"):
        _finite("--" + name.replace("_", "-"), getattr(args, name))
    band = args.band or ("0.25,10" if args.kind == "held" else "0.25,20")
    try:
        f_min, f_max = (float(v) for v in band.split(","))
    except ValueError:
        raise UsageError(f"--band: expected two frequencies F1,F2 in Hz, got {band!r}") from None
    params = _params(args)
    if args.kind == "held":
        _held_experiment(args, params, f_min, f_max)
        return
    if args.amplitude is None:
        args.amplitude = 0.01
    settings = SlidingSettings(direction=1 if args.direction == "extend" else -1,
                               bias_excess_V=args.bias_excess, amplitude_V=args.amplitude,
                               f_min_Hz=f_min, f_max_Hz=f_max, period_s=args.period,
                               periods=args.periods, stroke_m=args.stroke)
    summary = write_sliding_experiment(params, settings, Path(args.out), seed=args.seed,
                                       noise=not args.no_noise, force=args.force)
    op = summary["operating_point"]
    _emit(args, summary, f"{summary['samples']} samples written to {summary['files'][0]} (plot "
                         f"{summary['files'][1]}): sliding at {op['command_bias_V']:+.3g} V, "
                         f"{op['stroke_rate_m_per_s'] * 1e3:+.2f} mm/s about {op['stroke_m']:.4g} m, "
                         f"stroke {summary['stroke_min_m']:.4f}..{summary['stroke_max_m']:.4f} m, "
                         f"payload {op['payload_kg']:g} kg")


def _held_experiment(args, params, f_min: float, f_max: float) -> None:
    from tlw.plant.held_experiment import HeldSettings
    from tlw.plant.outputs import write_held_experiment
    amplitude = {} if args.amplitude is None else {
        "command_amplitude_V" if args.excitation_at == "command" else "reference_amplitude_m": args.amplitude}
    settings = HeldSettings(excitation_at=args.excitation_at, f_min_Hz=f_min, f_max_Hz=f_max,
                            period_s=args.period, periods=args.periods, stroke_m=args.stroke,
                            kp_V_per_m=args.kp, creep_rate_m_per_s=args.creep, **amplitude)
    summary = write_held_experiment(params, settings, Path(args.out), seed=args.seed,
                                    noise=not args.no_noise, force=args.force)
    op, loop, exc = summary["operating_point"], summary["loop"], summary["excitation"]
    _emit(args, summary, f"{summary['samples']} samples written to {summary['files'][0]} (plot "
                         f"{summary['files'][1]}): held by Kp {loop['kp_V_per_m']:.3g} V/m (crossover "
                         f"{loop['crossover_rad_per_s']:.3g} rad/s, gain margin {loop['gain_margin']:.3g}), "
                         f"set point creeping {loop['creep_rate_m_per_s'] * 1e3:+.1f} mm/s about "
                         f"{op['stroke_m']:.4g} m (valve at {op['command_bias_V']:+.3g} V), multisine "
                         f"{exc['amplitude_' + exc['unit']]:g} {exc['unit']} on the {exc['at']}, {exc['f_min_Hz']:g}-"
                         f"{exc['f_max_Hz']:g} Hz, period {exc['period_s']:g} s; piston stuck "
                         f"{100 * summary['stuck_fraction']:.0f} % of the record; payload {op['payload_kg']:g} kg"
                         + "".join(f"\n  warning: {w}" for w in summary["warnings"]))


def _cmd_linearise(args) -> None:
    from tlw.plant.linearise import linearise
    _finite("--stroke", args.stroke)
    _finite("--command", args.command)
    params = _params(args)
    _check_command(args.command, params)
    lm = linearise(params, args.stroke, args.command,
                   outputs=("stroke_m", "stroke_rate_m_per_s", "pressure_1_Pa", "pressure_2_Pa"))
    num = [float(c) for c in lm.tf.num[0][0]]
    den = [float(c) for c in lm.tf.den[0][0]]
    poles = [[float(p.real), float(p.imag)] for p in lm.ss.poles()]
    op = lm.operating_point
    payload = {"operating_point": dataclasses.asdict(op), "states": list(lm.state_names),
               "A": lm.ss.A.tolist(), "B": lm.ss.B.tolist(), "C": lm.ss.C.tolist(),
               "tf_command_to_stroke": {"num": num, "den": den}, "poles_rad_per_s": poles}
    _emit(args, payload, lm.describe())


def _cmd_identify(args) -> int:
    from tlw.identify_job import run_identify
    _finite("--split", args.split)
    if args.delay != "auto":
        _finite("--delay", args.delay)
    summary = run_identify(
        args.files, structure=args.model, order=args.order, validation=args.validation,
        split=args.split, inputs=args.inputs.split(","), outputs=args.outputs.split(","),
        integrator=args.integrator, mapping=args.mapping, free=args.free, params_file=args.params,
        out=Path(args.out), force=args.force, decimate=args.decimate, delay_s=args.delay,
        feedthrough=args.feedthrough, hold=args.hold, max_evaluations=args.max_evaluations,
        starts=args.starts, closed_loop=args.closed_loop)
    _emit(args, summary, summary.pop("text"))
    return 0 if summary.get("converged", True) else 1


def _cmd_design(args) -> int:
    from tlw.design_job import run_design
    summary = run_design(args.controller, model=args.model, params_file=args.params,
                         sample_time_s=args.sample_time, out=Path(args.out), force=args.force,
                         gate=args.gate, workers=args.workers, accept_model_risk=args.accept_model_risk,
                         plant_fmu=args.plant_fmu, fmu_map=args.fmu_map,
                         progress=lambda text: print(text, file=sys.stderr, flush=True))
    _emit(args, summary, summary.pop("text"))
    return 0 if summary["passed"] or not args.gate else 1


def _cmd_export(args) -> None:
    if args.plant:
        if args.export_format != "fmu":
            raise UsageError("--plant: the plant exports as --format fmu")
        for flag in ("model", "sample_time"):
            if getattr(args, flag) is not None:
                raise UsageError(f"--{flag.replace('_', '-')}: not used with --plant")
        _check_out_file("--out", args.out, (".fmu",), "FMU")
        from tlw.export.fmu import run_plant_export
        summary = run_plant_export(args.params, Path(args.out), args.force)
        _emit(args, summary, f"plant FMU written to {summary['file']} "
                             f"(FMI {summary['fmi_version']} {summary['kind']}; {', '.join(summary['binaries'])})")
        return
    if args.export_format != "c":
        raise UsageError("--controller: a controller exports as --format c")
    _finite("--sample-time", args.sample_time)
    _check_out_dir("--out", args.out)
    from tlw.export_job import run_export
    summary = run_export(args.controller, model=args.model, params_file=args.params,
                         sample_time_s=args.sample_time, out=Path(args.out), precision=args.precision,
                         force=args.force, export_format="c", accept_model_risk=args.accept_model_risk)
    _emit(args, summary, summary.pop("text"))


def _cmd_report(args) -> int:
    from tlw.report_job import run_report
    summary = run_report(study_file=args.study, spec_file=args.spec,
                         controllers=args.controllers.split(",") if args.controllers else None,
                         model=args.model, params_file=args.params, workdir=args.workdir,
                         scheduler=args.scheduler, workers=args.workers, montecarlo=args.montecarlo,
                         out=Path(args.out), force=args.force,
                         plant_fmu=args.plant_fmu, fmu_map=args.fmu_map)
    _emit(args, summary, summary.pop("text"))
    return 0 if summary["passed"] else 1


def _cmd_examples(args) -> None:
    from tlw.plant.outputs import write_examples
    files = write_examples(_params(args), Path(args.out), force=args.force)
    print(f"{len(files)} files written to {args.out}")


def _cmd_pipeline(args) -> None:
    from tlw.pipeline import run_pipeline
    summary = run_pipeline(_params(args), Path(args.out), force=args.force)
    _emit(args, summary, summary["text"])


_COMMANDS = {
    "kinematics": _cmd_kinematics, "fig3": _cmd_fig3, "fig56": _cmd_fig56,
    "simulate": _cmd_simulate, "experiment": _cmd_experiment, "linearise": _cmd_linearise, "identify": _cmd_identify,
    "design": _cmd_design, "report": _cmd_report, "export": _cmd_export,
    "examples": _cmd_examples,
    "pipeline": _cmd_pipeline,
}


def _misspelled_flag(parser: argparse.ArgumentParser, argv: list[str]) -> str | None:
    """A one-line error for the first flag the chosen command does not know, with the nearest
    known flags (argparse alone reports a missing required flag first, or the top-level
    usage)."""
    import difflib
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    name = next((a for a in argv if not a.startswith("-")), None)
    sub = commands.choices.get(name)
    if sub is None:
        return None
    known = [o for action in sub._actions for o in action.option_strings]
    for token in argv[argv.index(name) + 1:]:
        flag = token.split("=", 1)[0]
        if not flag.startswith("--") or flag in known or any(o.startswith(flag) for o in known):
            continue
        near = difflib.get_close_matches(flag, known, n=2, cutoff=0.6)
        hint = f"; did you mean {' or '.join(near)}?" if near else f"; see tlw {name} --help"
        return f"tlw {name}: error: unrecognized flag {flag}{hint}"
    return None


def main(argv: list[str] | None = None) -> int:
    """Run ``tlw`` with the arguments ``argv`` (default ``sys.argv[1:]``); returns the exit
    status."""
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    message = _misspelled_flag(parser, argv)
    if message:
        print(message, file=sys.stderr)
        return 2
    args = parser.parse_args(argv)
    name = args.subcommand
    previous = _install_sigterm()
    try:
        _check_inputs(args)
        _check_outputs(args)
        status = _COMMANDS[name](args)
        sys.stdout.flush()
    except TlwError as exc:
        return _error(name, str(exc))
    except Terminated:
        print(f"tlw {name}: terminated", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print(f"tlw {name}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader of stdout went away (``| head``): stop quietly, as other unix tools do;
        # stdout goes to /dev/null so that the interpreter's last flush does not fail again.
        _silence_stdout()
        return 141
    except MemoryError:
        return _error(name, "out of memory; the request is too large for this machine "
                            "(reduce the record length, model order or number of runs)")
    except RecursionError:
        return _error(name, "an input is nested too deeply to read")
    except OSError as exc:
        where = f"{exc.filename}: " if exc.filename else ""
        return _error(name, f"{where}{exc.strerror or exc}")
    finally:
        _restore_sigterm(previous)
    return int(status or 0)


def _error(name: str, message: str) -> int:
    try:
        print(f"tlw {name}: error: {_one_line(message)}", file=sys.stderr)
    except (BrokenPipeError, ValueError):
        pass
    return 2


def _install_sigterm():
    """SIGTERM handled as Ctrl-C (in the main thread only; signals cannot be set elsewhere)."""
    import threading
    if threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signal.SIGTERM, _raise_terminated)


def _restore_sigterm(previous) -> None:
    if previous is not None:
        signal.signal(signal.SIGTERM, previous)


def _silence_stdout() -> None:
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):
        pass        # not a real file descriptor (a test's capture): nothing to flush


#: Commands whose --out names a file: (accepted suffixes, what is written).
_OUT_FILES = {"simulate": ((".csv",), "stand-data CSV"), "experiment": ((".csv",), "stand-data CSV"),
              "identify": ((".json", ".mat"), "model (JSON or MATLAB)")}
_OUT_DIRS = ("fig3", "fig56", "design", "report", "examples", "pipeline")


#: Input files named by options: (option attribute, what, largest size [bytes]).
_INPUT_FILES = (("params", "parameter file", "toml"), ("study", "study definition", "toml"),
                ("spec", "specification", "toml"), ("mapping", "column mapping", "toml"),
                ("model", "model file", "json"))


def _check_inputs(args) -> None:
    """Input files given by option: regular files of bounded size (``/dev/zero`` is refused
    before it is read); existence and content are checked by their readers."""
    from tlw.plant.limits import MAX_JSON_BYTES, MAX_TOML_BYTES, check_input_file
    for attr, what, kind in _INPUT_FILES:
        path = getattr(args, attr, None)
        if path and Path(path).exists():
            check_input_file(path, MAX_TOML_BYTES if kind == "toml" else MAX_JSON_BYTES,
                             what=what, error=UsageError)


def _check_outputs(args) -> None:
    out = getattr(args, "out", None)
    if out is None:
        return
    if args.subcommand in _OUT_FILES:
        suffixes, what = _OUT_FILES[args.subcommand]
        _check_out_file("--out", out, suffixes, what)
    elif args.subcommand in _OUT_DIRS:
        _check_out_dir("--out", out)
    workdir = getattr(args, "workdir", None)
    if workdir:
        _check_out_dir("--workdir", workdir)


if __name__ == "__main__":
    sys.exit(main())
