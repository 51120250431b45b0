"""The one shape of every command line of the project (`daa`, `daa-world`, `daa-agent`, `daa-sitl`).

A typer app with ``-h`` / ``--help``, no shell-completion options, and a help flag listed without
click's ``<bool>`` value (it takes none, like every on/off flag here). Lives beside the wire formats
because agent and world both build command lines and may import nothing from each other.
"""
from __future__ import annotations

import inspect

import typer
import typer.core

HELP_OPTIONS = ["--help", "-h"]


def _plain(opt):
    if opt is not None:
        opt.metavar = ""  # a flag: nothing to show after its name
    return opt


def reflow(text: str | None) -> str | None:
    """A docstring as help: each paragraph's lines joined into one, so the terminal wraps it at its
    own width (typer keeps single line breaks after the first paragraph). Indented lines (command
    examples) and lists are kept as written."""
    if not text:
        return text
    out = []
    for para in inspect.cleandoc(text).split("\n\n"):
        lines = para.split("\n")
        if para.startswith("\b") or any(ln.startswith((" ", "\t", "- ", "* ", "|")) for ln in lines):
            out.append(para)
        else:
            out.append(" ".join(ln.strip() for ln in lines))
    return "\n\n".join(out)


class PlainHelpCommand(typer.core.TyperCommand):
    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.help = reflow(self.help)

    def get_help_option(self, ctx):
        return _plain(super().get_help_option(ctx))


class PlainHelpGroup(typer.core.TyperGroup):
    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.help = reflow(self.help)

    def get_help_option(self, ctx):
        return _plain(super().get_help_option(ctx))


class App(typer.Typer):
    """``typer.Typer`` whose commands and groups list their help flag plainly."""

    def __init__(self, **kw):
        kw.setdefault("context_settings", {"help_option_names": HELP_OPTIONS})
        super().__init__(add_completion=False, cls=PlainHelpGroup, **kw)

    def command(self, *args, cls=None, **kw):
        return super().command(*args, cls=cls or PlainHelpCommand, **kw)
