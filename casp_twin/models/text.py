"""User strings as data: the characters a name in a cell or motion file may hold.

Every name a user writes reaches a KRL comment or message, a CSV cell, a Markdown report, an
HTML page and a plot. A line break there ends a KRL comment and makes the rest of the name a
statement of the robot program; other control and format characters (bidirectional
overrides, zero-width marks) make a name read differently from what it is. So they are refused
when the file is read, with a one-line error naming the field and the character; each output
then renders the name as text in its own language (``casp_twin.outputs``).
"""

from __future__ import annotations

import unicodedata

#: Unicode categories refused in a name: controls (C0, DEL, C1), format characters (bidi
#: overrides, zero-width), line and paragraph separators, surrogates, private use, unassigned
REFUSED_CATEGORIES = ("Cc", "Cf", "Zl", "Zp", "Cs", "Co", "Cn")


def first_refused(text: str, allow: str = "") -> tuple[int, str] | None:
    """``(position, description)`` of the first character of ``text`` a name may not hold
    (``allow``: characters let through, e.g. ``"\\n\\t"`` in a free-text description), or
    None. The description names the code point: ``U+000A (LINE FEED)``."""
    for i, ch in enumerate(text):
        if ch in allow:
            continue
        if unicodedata.category(ch) in REFUSED_CATEGORIES:
            name = unicodedata.name(ch, None) or {"\n": "LINE FEED", "\r": "CARRIAGE RETURN", "\t": "TAB"}.get(ch, "a control character")
            return i, f"U+{ord(ch):04X} ({name})"
    return None


def refused_text_rule(text: str, allow: str = "") -> str | None:
    """The rule a string breaks, for a one-line error, or None when it is fine."""
    hit = first_refused(text, allow)
    if hit is None:
        return None
    i, what = hit
    return (f"must not contain control or format characters (line breaks, tabs, bidi overrides): {what} at character {i + 1}; "
            "names are written into KRL comments, CSV cells and reports")
