"""Text a user can type, upload or put in a link becomes page content only through here.

Panel's Markdown panes (and the alerts built on them) pass raw HTML through and give meaning to
Markdown's punctuation; HTML panes insert what they are given. :func:`as_markdown` and
:func:`as_html` turn any text into markup that shows exactly that text, nothing more.
"""

from __future__ import annotations

import html
import re
import string

__all__ = ["as_html", "as_markdown"]

# ASCII punctuation that CommonMark lets a backslash escape, less the characters that
# html.escape turns into entities (a backslash before an entity would show the entity's name)
_MARKDOWN_PUNCTUATION = re.compile(
    "([" + re.escape("".join(c for c in string.punctuation if c not in "&<>\"'")) + "])")


def as_html(text: object) -> str:
    """``text`` as HTML that displays it literally (line breaks kept)."""
    return html.escape(str(text)).replace("\n", "<br>")


def as_markdown(text: object) -> str:
    """``text`` as Markdown that displays it literally: no tag, link, emphasis or heading."""
    escaped = _MARKDOWN_PUNCTUATION.sub(r"\\\1", str(text))
    return html.escape(escaped).replace("\n", "<br>")
