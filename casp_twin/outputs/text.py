"""User strings as text in each output language: one function per language (issue 18, "names
are data everywhere").

A name a user writes (motion, load path, cell, robot, tool, fixture, material; a phase label
read back from a run's files) reaches a KRL program, a CSV file, a Markdown report, an HTML
page and a plot. Names with control or format characters are refused when a file is read
(:mod:`casp_twin.models.text`); these functions make whatever reaches a writer stay one piece of
text in that language, whoever wrote it:

* :func:`krl_comment` / :func:`krl_string` / :func:`krl_line`: KRL comments and message texts
  hold printable ASCII only (the controller reads the files as ANSI; a CR or LF ends a comment
  and makes the rest a statement); every other character is replaced by ``?`` and the program's
  header says so (:data:`KRL_REPLACED_NOTE`); a string has no ``"`` (``'`` instead) and a
  ``KrlMsg_T`` text at most 80 characters.
* :func:`csv_cell` / :func:`csv_field`: a cell that starts with ``=``, ``+``, ``-``, ``@``, tab
  or CR gets a leading ``'`` (OWASP CSV injection: a spreadsheet would read it as a formula);
  the field is quoted by the :mod:`csv` module (a ``,``, ``"`` or line break stays in its cell).
* :func:`md_text` / :func:`md_code`: Markdown that shows the text as it is (no HTML, link, image, code, emphasis,
  table cell, heading or list).
* :func:`html_text` / :func:`json_for_script`: HTML-escaped text; JSON safe inside a
  ``<script>`` element.
* :func:`mpl_plain`: matplotlib text without mathtext (``$...$`` is no markup).

Ordinary names (letters, digits, ``_``, ``-``, spaces, ``.``) come out unchanged in every
language, so the bundled examples' outputs do not change.
"""

from __future__ import annotations

import csv
import functools
import html
import io
import json
import re

# ------------------------------------------------------------------------------------ KRL
#: the statement a program's header carries when a character was replaced
KRL_REPLACED_NOTE = "names shown in ASCII: characters outside printable ASCII replaced by '?'"
#: KSS 8 user messages: a ``KrlMsg_T`` ``Msg_Txt[]`` holds at most 80 characters
KRL_MSG_MAX = 80
_KRL_BAD = re.compile(r"[^\x20-\x7e]")


def krl_comment(text) -> str:
    """``text`` for a KRL comment (after ``;``): one line of printable ASCII, every other
    character (line breaks, tabs, controls, non-ASCII) replaced by ``?``."""
    return _KRL_BAD.sub("?", str(text))


def krl_replaced(text) -> bool:
    """Whether :func:`krl_comment` replaces a character of ``text``."""
    return _KRL_BAD.search(str(text)) is not None


def krl_string(text, limit: int = KRL_MSG_MAX) -> str:
    """``text`` for the inside of a KRL string literal (a message text): :func:`krl_comment`,
    ``"`` as ``'`` (a KRL string cannot hold ``"``), ``;`` as ``,`` (a reader of the line never
    mistakes it for a comment), at most ``limit`` characters."""
    return krl_comment(text).replace('"', "'").replace(";", ",")[:limit]


def krl_line(line: str) -> str:
    """One line of a generated program as it may be written: :func:`krl_comment` of the whole
    line (the code the writer generates is printable ASCII already; a replaced character
    becomes ``?``, neither a quote, a ``;`` nor a line end, so no comment or string ends
    early). A line of printable ASCII comes back unchanged."""
    return krl_comment(line)


# ------------------------------------------------------------------------------------ CSV
_CSV_FORMULA = ("=", "+", "-", "@", "\t", "\r")


def csv_cell(text) -> str:
    """``text`` as a CSV cell value that no spreadsheet reads as a formula: a leading ``=``,
    ``+``, ``-``, ``@``, tab or CR gets a ``'`` in front (OWASP). Only for strings: numbers are
    written as numbers."""
    s = str(text)
    return "'" + s if s.startswith(_CSV_FORMULA) else s


@functools.lru_cache(maxsize=4096)
def csv_field(text) -> str:
    """``text`` as one CSV field, ready to join with ``,``: :func:`csv_cell`, quoted by the
    :mod:`csv` module where needed (a ``,``, ``"``, CR or LF in it); a plain word comes back
    as it is."""
    buf = io.StringIO()
    # the row terminator must hold CR and LF: the writer quotes a field holding one of its characters
    csv.writer(buf, lineterminator="\r\n").writerow([csv_cell(text)])
    return buf.getvalue()[:-2]


# ------------------------------------------------------------------------------- Markdown
_MD_SPECIAL = re.compile(r"([\\`*\[\]|~])")
_MD_TAG = re.compile(r"<(?=[A-Za-z/!?])")  # a '<' that could open an HTML tag, comment or declaration
_MD_ENTITY = re.compile(r"&(?=#?[A-Za-z0-9]+;)")  # an '&' that would start a character reference
# '_' opens or closes emphasis only next to a non-alphanumeric character (CommonMark's flanking
# rules): 'tensile_25kN' stays as it is, '_x_' becomes '\_x\_'
_MD_UNDERSCORE = re.compile(r"(?<![A-Za-z0-9])_|_(?![A-Za-z0-9])")
_MD_LEAD = re.compile(r"^(#|[+\-](?=[\s\-]|$)|=(?==*\s*$)|\d{1,9}[.)](?=\s|$))")  # a heading, list item or setext underline at a line start


def md_text(text) -> str:
    """User text for a Markdown report, shown as it is: one line; a ``<`` that could open HTML
    (a letter, ``/``, ``!`` or ``?`` after it) and an ``&`` that would start a character
    reference as entities; ``\\ ` * [ ] | ~`` backslash-escaped, ``_`` where it could start or
    end emphasis, ``(`` at the start (where it could follow a ``]`` of the report's own text),
    and a leading ``#``, ``>``, ``+``, ``-``, ``=`` or ``1.``. So a name adds neither raw HTML,
    links, images, code, emphasis, strikethrough, headings or lists nor breaks a table; every
    ``[`` and ``]`` of a name is escaped, so its ``(`` and ``)`` cannot form a link. A
    comparison such as ``0.555 < 1`` stays as it is (CommonMark shows it literally)."""
    s = " ".join(str(text).split())
    s = _MD_ENTITY.sub("&amp;", s)
    s = _MD_TAG.sub("&lt;", s)
    if s.startswith(">"):
        s = "&gt;" + s[1:]
    s = _MD_SPECIAL.sub(r"\\\1", s)
    s = _MD_UNDERSCORE.sub(r"\\_", s)
    if s.startswith("("):
        s = "\\" + s
    m = _MD_LEAD.match(s)
    if m:
        lead = m.group(1)
        s = ("\\" + lead if not lead[0].isdigit() else lead[:-1] + "\\" + lead[-1]) + s[len(lead):]
    return s


def md_code(text) -> str:
    """User text as a Markdown code span (a command line, a file name): `` `text` `` when it
    holds no backtick (inside a code span nothing else is markup), else :func:`md_text`."""
    s = " ".join(str(text).split())
    return f"`{s}`" if "`" not in s and s else md_text(s)


# ----------------------------------------------------------------------------------- HTML
def html_text(text) -> str:
    """User text for HTML (element content or an attribute value): one line, ``& < > " '``
    escaped, and the ``:`` of a ``://`` as ``&#58;`` (shown the same; the page's text then
    holds no URL, so the preview's check for external references,
    :func:`casp_twin.engines.preview.external_urls`, finds only what the page would fetch)."""
    return html.escape(" ".join(str(text).split()), quote=True).replace("://", "&#58;//")


def json_for_script(obj) -> str:
    """``obj`` as JSON for a ``<script type="application/json">`` element: ``<``, ``>`` and
    ``&`` as ``\\u`` escapes, so no text in it can close the element or open a comment; the
    ``:`` of a ``://`` as ``\\u003a`` (the same string; no URL in the page's text)."""
    return (json.dumps(obj).replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")
            .replace("://", "\\u003a//"))


# ----------------------------------------------------------------------------- matplotlib
def mpl_plain(fig) -> None:
    """Every text of the matplotlib figure ``fig`` (titles, labels, legends, annotations) as
    plain text: no mathtext (a ``$`` in a name is a dollar sign), no TeX."""
    from matplotlib.text import Text

    for t in fig.findobj(Text):
        t.set_parse_math(False)
        t.set_usetex(False)
