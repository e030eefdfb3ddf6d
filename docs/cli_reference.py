"""Write docs/cli.md, the command-line reference, from ``fbtrack.cli.build_parser()``.

Run ``python docs/cli_reference.py`` after changing a command; tests/test_docs.py fails while
docs/cli.md differs from what this writes. The page is rendered from the parser's actions (not
argparse's help text, whose layout changes between Python versions), so it reads the same
everywhere.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

OUT = Path(__file__).resolve().parent / "cli.md"


def _cell(text: object) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def _metavar(action: argparse.Action) -> str:
    if action.metavar is not None:
        return str(action.metavar)
    if action.choices is not None:
        return "{" + ",".join(str(c) for c in action.choices) + "}"
    return action.dest.upper()


def _takes_value(action: argparse.Action) -> bool:
    return action.nargs != 0


def _form(action: argparse.Action) -> str:
    """How the argument is written, e.g. ``--seconds SECONDS``, ``EXPERIMENT [EXPERIMENT ...]``."""
    mv = _metavar(action)
    value = {None: mv, "?": f"[{mv}]", "*": f"[{mv} ...]", "+": f"{mv} [{mv} ...]"}.get(
        action.nargs, mv if not isinstance(action.nargs, int) else " ".join([mv] * action.nargs))
    if not action.option_strings:
        return value
    names = ", ".join(action.option_strings)
    return f"{names} {value}" if _takes_value(action) else names


def _usage(prog: str, parser: argparse.ArgumentParser) -> str:
    parts = [prog]
    for a in parser._actions:
        if isinstance(a, argparse._HelpAction):
            continue
        if not a.option_strings:
            parts.append(_form(a))
            continue
        name = max(a.option_strings, key=len)
        text = f"{name} {_form_value(a)}" if _takes_value(a) else name
        parts.append(text if a.required else f"[{text}]")
    lines, line = [], ""
    for part in parts:  # wrapped between arguments, never inside one
        if line and len(line) + 1 + len(part) > 88:
            lines.append(line)
            line = "    " + part
        else:
            line = f"{line} {part}" if line else part
    return "\n".join([*lines, line])


def _form_value(action: argparse.Action) -> str:
    mv = _metavar(action)
    return {"?": f"[{mv}]", "*": f"[{mv} ...]", "+": f"{mv} [{mv} ...]"}.get(action.nargs, mv)


def _default(action: argparse.Action) -> str:
    d = action.default
    if d is None or d is False or d == [] or d == argparse.SUPPRESS or not _takes_value(action):
        return ""
    return f"`{d}`"


def render() -> str:
    """The Markdown of docs/cli.md."""
    from fbtrack.cli import build_parser

    parser = build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    helps = {c.dest: c.help for c in sub._choices_actions}
    lines = [
        "# Command line reference",
        "",
        "<!-- Written by `python docs/cli_reference.py` from `fbtrack.cli.build_parser()`; "
        "do not edit by hand. -->",
        "",
        f"{parser.description}",
        "",
        "Every command is `fbtrack COMMAND ...` (`fbtrack --version` prints the version); "
        "`fbtrack COMMAND --help` prints its arguments, listed here too. Bad input is one "
        "line on stderr naming the file and the problem, exit code 2. "
        "Each command calls a public Python function (the [walk-through](walkthrough.md) and "
        "the [Python API](api.md) call the same ones).",
        "",
        "| command | what it does |",
        "|---|---|",
    ]
    lines += [f"| [`{name}`](#fbtrack-{name}) | {_cell(helps.get(name, ''))} |"
              for name in sub.choices]
    for name, p in sub.choices.items():
        lines += ["", f"## fbtrack {name}", ""]
        about = p.description or helps.get(name) or ""
        if about:
            lines += [_cell(about), ""]
        lines += ["```text", _usage(f"fbtrack {name}", p), "```", "",
                  "| argument | default | meaning |", "|---|---|---|"]
        for a in p._actions:
            if isinstance(a, argparse._HelpAction):
                continue
            lines.append(f"| `{_cell(_form(a))}` | {_default(a)} | {_cell(a.help or '')} |")
    return "\n".join(lines) + "\n"


def main() -> int:
    OUT.write_text(render())
    print(OUT)
    return 0


if __name__ == "__main__":
    sys.exit(main())
