"""Command line: ``python -m sharedgrasp <command>``.

Each command lives in its own module exposing ``add_arguments(parser)`` and ``main(args) -> int``;
those modules import heavy libraries inside ``main`` only, so ``--help`` stays fast. Library code
raises :class:`~sharedgrasp.errors.SharedGraspError`; this is the one place that exits.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

# Command name -> (module, one-line help). The one list of commands.
COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("sharedgrasp.experiments.run_command", "run one teleoperation session in simulation"),
    "heatmap": (
        "sharedgrasp.experiments.heatmap_command",
        "workspace heat map of best penalised manipulability (Fig. 6)",
    ),
    "build-templates": ("sharedgrasp.experiments.build_templates_command", "build the template library"),
    "compensate-eval": ("sharedgrasp.experiments.compensate_eval_command", "compensation accuracy (Fig. 4)"),
    "study": (
        "sharedgrasp.experiments.study_command",
        "simulated user study, both experiments (Fig. 11, 13)",
    ),
    "replay": (
        "sharedgrasp.experiments.replay_command",
        "replay a recorded session through a condition or policy",
    ),
    "tlx": (
        "sharedgrasp.experiments.tlx_command",
        "administer NASA-TLX for a session and store it beside it",
    ),
}


def add_common_arguments(parser: argparse.ArgumentParser, *, default_out: str) -> None:
    """``--seed`` and ``--out``, which every computing command takes."""
    parser.add_argument("--seed", type=int, default=0, help="random seed; the same seed gives the same run")
    parser.add_argument("--out", default=default_out, help=f"output directory (default: {default_out})")


def add_runner_arguments(parser: argparse.ArgumentParser) -> None:
    """``--workers``, ``--backend`` and ``--address`` of the commands that run jobs (:mod:`sharedgrasp.jobs`)."""
    parser.add_argument(
        "--workers", type=int, default=0, help="parallel workers (default 0 = all cores; 1 = in this process)"
    )
    parser.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="local processes (default) or Ray tasks (needs the ray extra: pip install 'sharedgrasp[ray]')",
    )
    parser.add_argument(
        "--address",
        default=None,
        help="with --backend ray: the cluster to use, 'auto' or HOST:PORT (default: start a local Ray "
        "instance with --workers CPUs)",
    )


def runner_backend(args: argparse.Namespace):
    """The job backend named by :func:`add_runner_arguments`' flags."""
    from sharedgrasp.jobs import make_backend

    return make_backend(args.backend, workers=args.workers, address=args.address)


def _version_text() -> str:
    from sharedgrasp import __version__, _core

    return f"sharedgrasp {__version__} (extension: {_core.build_info()})"


class _VersionAction(argparse.Action):
    def __call__(self, parser, namespace, values, option_string=None):
        print(_version_text())
        parser.exit()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m sharedgrasp", description=__doc__.splitlines()[0])
    parser.add_argument("--version", nargs=0, action=_VersionAction, help="print the version and exit")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="<command>")
    for name, (module_name, help_text) in COMMANDS.items():
        module = importlib.import_module(module_name)
        cmd = sub.add_parser(name, help=help_text, description=(module.__doc__ or help_text).strip())
        module.add_arguments(cmd)
        cmd.set_defaults(_module=module_name)
    return parser


def main(argv: list[str] | None = None) -> int:
    # Open3D and other wheels each bundle an OpenMP runtime; spinning runtimes fight for cores.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    # Small matrix products are faster single-threaded than with BLAS's pool on a few cores.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s"
    )
    if args.command is None:
        parser.print_help()
        return 2
    from tqdm.contrib.logging import logging_redirect_tqdm

    from sharedgrasp.errors import SharedGraspError

    module = importlib.import_module(args._module)
    try:
        # Log lines go above a command's progress bar (run, study, heatmap, build-templates ...)
        # instead of splitting it; without a bar they are written as before.
        with logging_redirect_tqdm():
            return int(module.main(args) or 0)
    except SharedGraspError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
