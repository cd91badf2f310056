"""Entry point `sgpose`: global options, the registered commands, exit codes.

Exit codes: 0 success or already done, 1 runtime error, 2 usage error, 3 invalid input data,
130 interrupted (Ctrl-C), 143 terminated (SIGTERM); either leaves no temporary behind.
Errors are one line on stderr (a traceback only with -v); with --json also one JSON document
on stdout.
"""

from __future__ import annotations

import json
import signal
import sys
import traceback
from pathlib import Path

import click

from sgpose_cli import __version__
from sgpose_cli.cli.common import AppContext
from sgpose_cli.errors import SgposeError


class _Cli(click.Group):
    """The top group; keeps the command line it parsed (parallel workers run it again)."""

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        ctx.meta["sgpose.argv"] = list(args)
        return super().parse_args(ctx, args)


@click.group(cls=_Cli, context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--workspace", "-w", type=click.Path(path_type=Path, file_okay=False),
              envvar="SGPOSE_WORKSPACE", default=".", show_default=True,
              help="Workspace root (a BOP dataset root for sgpose's outputs, plus .sgpose/).")
@click.option("--verbose", "-v", is_flag=True, help="More logs; tracebacks on errors.")
@click.option("--quiet", "-q", is_flag=True, help="No logs or progress bars.")
@click.version_option(__version__, prog_name="sgpose")
@click.pass_context
def cli(ctx: click.Context, workspace: Path, verbose: bool, quiet: bool) -> None:
    """sgpose: CAD-free BOP-format training data for 6D pose from ~10 posed views."""
    ctx.obj = AppContext(workspace=workspace, verbose=verbose, quiet=quiet,
                         argv=ctx.meta.get("sgpose.argv", []))


def _register() -> None:
    from sgpose_cli.cli.cmd_eval import eval_cmd
    from sgpose_cli.cli.cmd_example import make_example_cmd
    from sgpose_cli.cli.cmd_generate import export_bop_cmd, render_occluded_cmd
    from sgpose_cli.cli.cmd_masks import masks_cmd
    from sgpose_cli.cli.cmd_pose import train_pose_cmd
    from sgpose_cli.cli.cmd_reconstruct import reconstruct_cmd
    from sgpose_cli.cli.cmd_refine import refine_cmd
    from sgpose_cli.cli.cmd_render_view import render_view_cmd
    from sgpose_cli.cli.cmd_status import status_cmd, validate_cmd
    from sgpose_cli.cli.cmd_views import select_views_cmd

    for cmd in (make_example_cmd, validate_cmd, masks_cmd, select_views_cmd, reconstruct_cmd,
                render_occluded_cmd, export_bop_cmd, train_pose_cmd, eval_cmd, refine_cmd,
                render_view_cmd, status_cmd):
        cli.add_command(cmd)


_register()


class Terminated(BaseException):
    """SIGTERM, raised in the main thread so that every atomic write cleans up as on Ctrl-C."""


def _on_sigterm(signum, frame) -> None:
    raise Terminated()


def _error_json(args: list[str], code: int, message: str) -> None:
    """With --json, an error too is one JSON document on stdout."""
    if "--json" in args:
        sys.stdout.write(json.dumps({"status": "error", "exit": code, "message": message})
                         + "\n")


def main(argv: list[str] | None = None) -> int:
    """Run the CLI and map every outcome to the documented exit code."""
    args = list(sys.argv[1:] if argv is None else argv)
    verbose = "-v" in args or "--verbose" in args
    old = signal.signal(signal.SIGTERM, _on_sigterm)
    message = ""
    try:
        rv = cli.main(args=args, prog_name="sgpose", standalone_mode=False)
        code = rv if isinstance(rv, int) else 0
    except (KeyboardInterrupt, click.exceptions.Abort):
        message, code = "interrupted", 130
        click.echo("sgpose: interrupted", err=True)
    except Terminated:
        message, code = "terminated (SIGTERM)", 143
        click.echo("sgpose: terminated", err=True)
    except click.ClickException as e:
        e.show()
        message, code = e.format_message(), e.exit_code
    except SgposeError as e:
        if verbose:
            traceback.print_exc()
        click.echo(f"sgpose: error: {e}", err=True)
        message, code = str(e), e.exit_code
    except BrokenPipeError:
        sys.stderr.close()
        code = 1
    except Exception as e:  # noqa: BLE001 - one line, not a traceback, unless -v
        if verbose:
            traceback.print_exc()
        click.echo(f"sgpose: error: {type(e).__name__}: {e}", err=True)
        message, code = f"{type(e).__name__}: {e}", 1
    finally:
        signal.signal(signal.SIGTERM, old)
    if code and message:
        _error_json(args, code, message)
    if argv is None:
        sys.stdout.flush()
        sys.exit(code)
    return code


if __name__ == "__main__":
    main()
