# SPDX-License-Identifier: GPL-3.0-or-later
"""Text for the one-line messages of the file readers (viscera.io, viscera.surface_readers)."""


def one_line(text, limit: int = 200) -> str:
    """text on one printable line of at most limit characters (whitespace runs become one space)."""
    text = " ".join(str(text).split())
    text = "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)
    return text if len(text) <= limit else text[: limit - 3] + "..."
