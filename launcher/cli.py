"""The `formation` command: one typer app whose subcommands delegate to each package."""

import typer

from formation.cli import rigidity

app = typer.Typer(no_args_is_help=True, help="Bearing-formation NMPC runtime.",
                  pretty_exceptions_show_locals=False)


@app.callback()
def main() -> None:
    """Fly quadrotor bearing formations with per-agent NMPC over Zenoh."""


app.command("rigidity")(rigidity)
