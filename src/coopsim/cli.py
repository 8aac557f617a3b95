"""The coopsim command line.

    coopsim run SCENARIO [--mode kinematic|dynamic] [--out DIR] [--duration S]
                [--set dotted.key=VALUE ...]
    coopsim check SCENARIO [--json] [--set ...]
    coopsim compare SCENARIO [--out DIR] [--video]
    coopsim render OUTPUT_DIR [--quality preview|final] [--camera follow|top] [--still T]
    coopsim sweep SCENARIO --param KEY=start:stop:step ...   (docs/SWEEPS.md)
    coopsim delay-margin SCENARIO

Exit codes: 0 the run completed, 2 bad input (a message, no traceback), 3 diverged,
130 interrupted (Ctrl-C), 143 terminated (SIGTERM): the outputs so far are written.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
from pathlib import Path

from coopsim import __version__, interrupts
from coopsim.constants import (
    EXIT_DIVERGED,
    EXIT_INPUT,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_TERMINATED,
    MODES,
    default_out,
    exit_code,
)
from coopsim.errors import CoopsimError


def scenario_args(p: argparse.ArgumentParser) -> None:
    """SCENARIO, --set and --duration: the arguments every scenario command takes."""
    p.add_argument("scenario", help="scenario YAML file")
    p.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scenario key, VALUE parsed as YAML (repeatable)",
    )
    p.add_argument("--duration", type=float, help="override the simulated duration (s)")
    p.add_argument(
        "--controller",
        action=_ControllerOption,
        metavar="MODULE:CLASS",
        help="a controller of your own in place of the paper's law (the scenario key "
        "controller.custom; docs/API.md)",
    )


class _ControllerOption(argparse.Action):
    """--controller X is --set controller.custom=X: one path for every command."""

    def __call__(self, parser, namespace, values, option_string=None):
        sets = list(getattr(namespace, "sets", None) or [])
        sets.append(f"controller.custom={values}")
        namespace.sets = sets


def parser() -> argparse.ArgumentParser:
    from coopsim.render import cli as render_cli
    from coopsim.sweep import cli as sweep_cli

    ap = argparse.ArgumentParser(prog="coopsim", description=__doc__.split("\n")[0])
    ap.add_argument("--version", action="version", version=f"coopsim {__version__}")
    sub = ap.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="simulate a scenario and write its output folder")
    scenario_args(run)
    run.add_argument("--mode", choices=MODES, default=MODES[0])
    run.add_argument("--out", type=Path, help="output folder (default renders/<name>/<mode>)")
    run.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    render_cli.add_video_options(run)
    check = sub.add_parser("check", help="the theory report, without simulating")
    scenario_args(check)
    check.add_argument("--json", action="store_true", help="print the report as JSON")
    compare = sub.add_parser("compare", help="run kinematic and dynamic and compare them")
    scenario_args(compare)
    compare.add_argument("--out", type=Path, help="output folder (default renders/<name>/compare)")
    render_cli.add_video_options(compare, name="compare.mp4")
    render_cli.add_to(sub)
    sweep_cli.add_to(sub)
    return ap


def load(args):
    """The scenario of a command: SCENARIO with --set and --duration applied."""
    from coopsim.config import apply_overrides, parse_scenario, read_yaml

    data = read_yaml(args.scenario)
    sets = list(args.sets)
    if args.duration is not None:
        sets.append(f"duration={args.duration}")
    return parse_scenario(apply_overrides(data, sets), source=args.scenario)


def cmd_run(args) -> int:
    from coopsim.render import cli as render_cli
    from coopsim.results import result_table
    from coopsim.runner import run_scenario

    scn = load(args)
    render_cli.prepare_video(args)  # picks MUJOCO_GL before a dynamic run imports mujoco
    out = args.out or default_out(scn.name, args.mode, scn.output.dir)
    res = run_scenario(
        scn,
        args.mode,
        out,
        plots_on=False if args.no_plots else None,
        echo=lambda line: print(line, flush=True),
    )
    if res.summary["status"] == "interrupted":
        record_signal(out)
    print(result_table(res.summary))
    print(f"  output: {out}")
    if args.video and res.summary["status"] != "interrupted":
        from coopsim.render import render_video

        print(f"  video: {render_video(out, **render_cli.video_kwargs(args))}")
    return exit_code(res.summary["status"])


def cmd_check(args) -> int:
    """The theory report (theorem, assumptions, c, tau* or why not, the delay margin, the
    numerical horizon) and, for robots, the wheel feasibility of the kinematic solution
    (coopsim.analysis.feasibility: one kinematic run). Exit 2 when an assumption fails and
    checks are enforced; feasibility only informs."""
    from coopsim.analysis.feasibility import format_feasibility, kinematic_feasibility
    from coopsim.build import build
    from coopsim.theory import failed, format_report, report

    scn = load(args)
    built = build(scn)
    rep = report(built)
    feas = kinematic_feasibility(built)
    if args.json:
        print(json.dumps({**rep, "feasibility": feas}, indent=2))
    else:
        print(f"scenario {scn.name}")
        print(format_report(rep))
        print(format_feasibility(feas))
    return EXIT_INPUT if failed(rep) and scn.checks.enforce else EXIT_OK


def cmd_compare(args) -> int:
    from coopsim.analysis.compare import table
    from coopsim.render import cli as render_cli
    from coopsim.runner import run_compare

    scn = load(args)
    render_cli.prepare_video(args)
    out = args.out or default_out(scn.name, "compare", scn.output.dir)
    try:
        cmp = run_compare(scn, out)
    except KeyboardInterrupt:
        record_signal(out / "kinematic")
        raise
    print(table(cmp))
    print(f"  output: {out}")
    if "interrupted" in cmp["status"].values():
        record_signal(out, out / "kinematic", out / "dynamic")
        return EXIT_INTERRUPTED
    if args.video:
        from coopsim.render import render_side_by_side

        path = render_side_by_side(
            out / "kinematic",
            out / "dynamic",
            out / "compare.mp4",
            labels=("kinematic", "dynamic"),
            **render_cli.video_kwargs(args),
        )
        print(f"  video: {path}")
    bad = [s for s in cmp["status"].values() if s != "completed"]
    return EXIT_DIVERGED if bad else EXIT_OK


class Terminated(KeyboardInterrupt):
    """Raised in the main thread when SIGTERM arrives, so that a terminated command takes
    Ctrl-C's path (the outputs so far written, no partial file) and exits 143."""


CAUSES = {"SIGINT": "interrupted by the user (SIGINT)", "SIGTERM": "terminated (SIGTERM)"}
_stopped_by: list[str] = []  # the signal that stopped the command main() is running


def _on_sigterm(signum, frame) -> None:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # once: the shutdown is not cut short
    _stopped_by.append("SIGTERM")
    interrupts.note()
    raise Terminated(CAUSES["SIGTERM"])


def _on_sigint(signum, frame) -> None:
    """Python's own Ctrl-C (KeyboardInterrupt), with the signal noted: an extension that
    swallows the interrupt and raises an error of its own in its place (pybind11, when it
    arrives while MuJoCo's bindings convert an argument: "incompatible function
    arguments") still ends the command as interrupted."""
    _stopped_by.append("SIGINT")
    interrupts.note()
    raise KeyboardInterrupt


def _redeliver(previous):
    """An unraisable hook: a Terminated (or KeyboardInterrupt) that Python swallowed,
    because the signal arrived inside a finaliser or an import lock's callback ("Exception
    ignored in ..."), is sent again, so that it is raised where it can stop the command;
    anything else goes to ``previous``."""

    def hook(unraisable) -> None:
        exc = unraisable.exc_value
        if not isinstance(exc, KeyboardInterrupt):
            previous(unraisable)
            return
        sent = signal.SIGINT
        if isinstance(exc, Terminated):
            signal.signal(signal.SIGTERM, _on_sigterm)
            sent = signal.SIGTERM
        # from a thread, a little later: sent from here, it would be raised in this hook,
        # where it is ignored again
        threading.Timer(0.05, os.kill, (os.getpid(), sent)).start()

    return hook


def record_signal(*folders: Path) -> None:
    """Name the signal in the ``cause`` of the interrupted runs in ``folders`` (their
    summary.json, and comparison.json): the loop writes SIGINT's cause for any
    KeyboardInterrupt, so a SIGTERM is written in here, after the run."""
    from coopsim.results import write_json

    if not _stopped_by or _stopped_by[-1] == "SIGINT":
        return
    cause = CAUSES[_stopped_by[-1]]
    for folder in folders:
        for path in (Path(folder) / "summary.json", Path(folder) / "comparison.json"):
            try:
                doc = json.loads(path.read_text())
            except (OSError, ValueError):
                continue
            entries = [doc, *doc.get("stopped", {}).values()]
            changed = False
            for e in entries:
                if e.get("status") == "interrupted" and e.get("cause") != cause:
                    e["cause"], changed = cause, True
            if changed:
                write_json(path, doc)


def main(argv: list[str] | None = None) -> int:
    """The command line: the exit code of the command (EXIT_* in coopsim.constants)."""
    from coopsim.render import cli as render_cli
    from coopsim.sweep import cli as sweep_cli

    args = parser().parse_args(argv)
    handlers = {"run": cmd_run, "check": cmd_check, "compare": cmd_compare}
    handlers.update(render_cli.handlers())
    handlers.update(sweep_cli.handlers())
    _stopped_by.clear()
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _on_sigterm) if main_thread else None
    # Ctrl-C noted as it is raised, where it is Python's (not ignored, not the caller's)
    own_sigint = main_thread and signal.getsignal(signal.SIGINT) is signal.default_int_handler
    if own_sigint:
        signal.signal(signal.SIGINT, _on_sigint)
    unraisable = sys.unraisablehook
    if main_thread:
        sys.unraisablehook = _redeliver(unraisable)
    seen = interrupts.received
    try:
        code = handlers[args.command](args)
    except CoopsimError as exc:
        print(f"coopsim: error: {exc}", file=sys.stderr)
        code = EXIT_INPUT
    except KeyboardInterrupt:
        code = EXIT_INTERRUPTED
    except Exception:
        if interrupts.received == seen:
            raise
        code = EXIT_INTERRUPTED  # a signal's KeyboardInterrupt, turned into another error
    finally:
        if main_thread:  # None: a handler not set from Python; put the default back
            signal.signal(signal.SIGTERM, signal.SIG_DFL if previous is None else previous)
            sys.unraisablehook = unraisable
        if own_sigint:
            signal.signal(signal.SIGINT, signal.default_int_handler)
    if code == EXIT_INTERRUPTED:  # the outputs so far are written
        stopped_by = (_stopped_by or ["SIGINT"])[-1]
        print(f"coopsim: {CAUSES[stopped_by]}", file=sys.stderr)
        code = EXIT_TERMINATED if stopped_by == "SIGTERM" else EXIT_INTERRUPTED
    return code


if __name__ == "__main__":
    raise SystemExit(main())
