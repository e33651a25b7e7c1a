"""The ``mvp`` command: one sub-command per pipeline stage (plus ``predict``)."""

from __future__ import annotations

import typer

app = typer.Typer(
    name="mvp",
    help="Learn where a robot's camera should look before it grasps (MVPNet pipeline).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode="markdown",  # paragraphs rewrapped (rich mode keeps the docstrings' line breaks)
)


@app.callback()
def main() -> None:
    """mvp: render -> score -> optimum -> samples -> train -> evaluate (run them with `dvc repro`)."""


def _register() -> None:
    import importlib
    import pkgutil

    import stages

    for mod in pkgutil.iter_modules(stages.__path__):
        if mod.name.startswith("_") or mod.name == "cli":
            continue
        module = importlib.import_module(f"stages.{mod.name}")
        command = getattr(module, "COMMAND", None)
        if command is not None:
            app.command(name=mod.name)(command)


_register()

if __name__ == "__main__":
    app()
