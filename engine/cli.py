"""The `hetflow` command. Each sub-command lives in its own module, which exposes
`add_cli(subparsers)`; that function adds its parser and sets `func(args) -> int`.
Modules keep heavy imports (numba, trimesh, rerun) inside `func`, so `hetflow --help` is fast."""
import argparse
import importlib
import os
import sys

from .errors import HetflowError

COMMAND_MODULES = (
    "hetflow.commands",        # run, info
    "hetflow.tools.bench",     # bench fluid | paper | gpu ...
    "hetflow.tools.voxelize",  # voxelize MESH -o assets/NAME.npz
    "hetflow.recording_compare",  # compare A.rrd B.rrd -o AB.rrd
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hetflow", description="SPH fluid with two-way coupled rigid bodies, scheduled on "
        "CUDA and CPU cores: run scenes, benchmark, voxelize meshes into particle assets.")
    from . import __version__
    parser.add_argument("--version", action="version", version=f"hetflow {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).add_cli(sub)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except HetflowError as exc:
        print(f"hetflow: error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # Ctrl-C: one line, recordings already closed by the command
        print(f"hetflow: interrupted ({args.command})", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `hetflow info | head`: the reader left early; not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
