"""The ``monoshot`` command line.

Each sub-command lives in ``worker/commands/<name>.py`` and exposes ``add_arguments(parser)`` and
``run(args) -> int``. Modules are imported only when their command runs, so ``monoshot analyze`` never
pays for FastAPI or SQLAlchemy.

Exit codes: 0 success, 2 a user's mistake (one line on stderr: what is wrong and how to fix it),
1 an internal error.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "analyze": ("worker.commands.analyze", "analyse a video: release, speed, angles, 3D flight"),
    "synth": ("worker.commands.synth", "render a synthetic clip with motion-capture-style truth"),
    "validate": ("worker.commands.validate", "compare a result with ground truth (the study's metrics)"),
    "sync": ("worker.commands.sync", "offset between a ball-drop clip and mocap truth"),
    "serve": ("worker.commands.serve", "start the API and web pages"),
    "worker": ("worker.commands.worker_cmd", "start a job worker"),
    "migrate": ("worker.commands.migrate", "apply database migrations (alembic upgrade head)"),
    "run": ("worker.commands.run_all", "apply migrations, start the API and one worker"),
    "models": ("worker.commands.models", "install or list the engine's model files"),
    "train-release": ("worker.commands.train_release", "train ReleaseRelationNet and export it to ONNX"),
    "export-release-labels": ("worker.commands.export_labels",
                              "export coach-corrected release frames as training data"),
}


from worker.commands import UsageError  # noqa: E402  (re-exported: the commands raise it)

__all__ = ["COMMANDS", "UsageError", "build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="monoshot", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name != module:
                raise
            p.set_defaults(_missing=module)
            continue
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    from worker.pipeline.errors import PipelineError

    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    if not args.command:
        parser.print_help(sys.stderr)
        return 2
    if getattr(args, "_missing", None):
        print(f"monoshot: the command '{args.command}' is not available in this build", file=sys.stderr)
        return 2
    try:
        return int(args._run(args) or 0)
    except (PipelineError, UsageError) as exc:
        print(f"monoshot {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except FileNotFoundError as exc:
        print(f"monoshot {args.command}: error: file not found: {exc.filename}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("monoshot: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    # Run through the imported module, not this __main__ copy, so the UsageError that commands import
    # from worker.cli is the class caught above (python -m worker.cli would otherwise define two).
    from worker.cli import main as _main

    raise SystemExit(_main())
