"""The CLI's terminal: what the server says is shown as text, never as markup or control codes.

Study, parameter and worker names, config values and error messages come from the server (and
so from whoever can create a study): rich would read `[/]` in one as markup (and crash on it),
`walker [v1]` as a style tag (printing `walker`), `:warning:` as an emoji; an ESC or OSC 8
sequence in one would reach the terminal as a colour, a cursor move or a hyperlink to anywhere.
Every string this console renders, table cells and titles included, goes through
`formatting.text` first, with markup and emoji off; styles are applied with rich's `Text`, never
written into strings.
"""

from __future__ import annotations

from typing import Any

from rich.console import Console
from rich.text import Text

from autorl.client import formatting as fmt

__all__ = ["PlainConsole", "console"]


class PlainConsole(Console):
    def __init__(self, **kwargs: Any) -> None:
        kwargs.setdefault("markup", False)
        kwargs.setdefault("emoji", False)
        super().__init__(**kwargs)

    def render_str(self, text: str, **kwargs: Any) -> Text:
        # Every str a table, a title or print() hands rich passes here: no call site can forget.
        kwargs["markup"] = False
        kwargs["emoji"] = False
        return super().render_str(fmt.text(text), **kwargs)


console = PlainConsole()
