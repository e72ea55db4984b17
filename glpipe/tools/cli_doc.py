"""The command-line reference page, generated from glpipe's own argparse parser.

    python -m glpipe.tools.cli_doc            # prints the Markdown

The documentation site's build inserts it into docs/reference/cli.md (scripts/mkdocs_hooks.py
replaces the page's ``<!-- glpipe-cli-reference -->`` marker), so the page cannot drift from
the options the parser accepts: every command's ``--help``, as ``glpipe COMMAND --help`` prints
it at a fixed width.
"""
from __future__ import annotations

import argparse
import os

from glpipe.tools.cli import build_parser

WIDTH = 100     # the help text's wrapping width, fixed so the page does not depend on a terminal


def _commands(parser: argparse.ArgumentParser, prefix: str):
    """(``glpipe render``, its parser, its one-line help) for every command, nested ones too,
    in the order the parser lists them."""
    for action in parser._actions:                      # argparse keeps its actions here only
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help for a in action._choices_actions}
            for name, sub in action.choices.items():
                yield f"{prefix} {name}", sub, helps.get(name) or ""
                yield from _commands(sub, f"{prefix} {name}")


def command_names() -> list[str]:
    """Every command the parser has, as typed: ``glpipe render``, ``glpipe shaders export``."""
    return [name for name, _sub, _help in _commands(build_parser(), "glpipe")]


def _help_text(parser: argparse.ArgumentParser) -> str:
    saved = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = str(WIDTH)           # argparse's HelpFormatter reads the width here
    try:
        return parser.format_help().rstrip()
    finally:
        if saved is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = saved


def cli_markdown() -> str:
    """The reference: glpipe's own options, then a section per command with its --help."""
    parser = build_parser()
    lines = ["Generated from `glpipe.tools.cli.build_parser()` by `python -m glpipe.tools.cli_doc` "
             "when the site is built; do not edit by hand. What the commands do, with examples: "
             "[Command line](command-line.md).", "",
             "| command | what it does |", "|---|---|"]
    commands = list(_commands(parser, "glpipe"))
    for name, _sub, help_ in commands:
        anchor = name.replace(" ", "-")
        lines.append(f"| [`{name}`](#{anchor}) | {help_} |")
    lines += ["", "## `glpipe`", "", "```text", _help_text(parser), "```", ""]
    for name, sub, _help in commands:
        lines += [f"## `{name}` {{#{name.replace(' ', '-')}}}", "", "```text", _help_text(sub), "```", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    print(cli_markdown())
