"""The small Markdown the project writes (audit.md, scenarios.md, summary.md) as HTML.

Only what those files use: ATX headings, pipe tables (``\\|`` escapes a bar in a cell),
``-`` lists, paragraphs, ``**bold**`` and ```code```. Everything is HTML-escaped first.
"""

from __future__ import annotations

import html
import re

__all__ = ["md_to_html", "split_sections"]

_BOLD = re.compile(r"\*\*(.+?)\*\*")
_CODE = re.compile(r"`([^`]+)`")


def _inline(text: str) -> str:
    s = html.escape(text, quote=False)
    s = _CODE.sub(r"<code>\1</code>", s)
    s = _BOLD.sub(r"<strong>\1</strong>", s)
    return s.replace("\\|", "|")


def _cells(line: str) -> list[str]:
    body = line.strip()
    body = body[1:] if body.startswith("|") else body
    body = body[:-1] if body.endswith("|") and not body.endswith("\\|") else body
    return [c.strip() for c in re.split(r"(?<!\\)\|", body)]


def md_to_html(text: str, shift: int = 1) -> str:
    """HTML of ``text`` (module docstring); headings are shifted down ``shift`` levels
    (``#`` → ``<h2>`` by default) so they sit under the page's own."""
    out: list[str] = []
    para: list[str] = []
    lines = text.splitlines()
    i = 0

    def flush() -> None:
        if para:
            out.append("<p>" + " ".join(_inline(p) for p in para) + "</p>")
            para.clear()

    while i < len(lines):
        line = lines[i]
        st = line.strip()
        if not st:
            flush()
            i += 1
            continue
        m = re.match(r"^(#{1,6})\s+(.*)$", st)
        if m:
            flush()
            level = min(6, len(m.group(1)) + shift)
            out.append(f"<h{level}>{_inline(m.group(2))}</h{level}>")
            i += 1
            continue
        if st.startswith("|"):
            flush()
            rows = []
            while i < len(lines) and lines[i].strip().startswith("|"):
                rows.append(lines[i])
                i += 1
            head, body = rows[0], rows[1:]
            if body and re.fullmatch(r"\|?[\s:|-]+\|?", body[0].strip()):
                body = body[1:]
            t = ['<table class="md"><thead><tr>'
                 + "".join(f"<th>{_inline(c)}</th>" for c in _cells(head)) + "</tr></thead><tbody>"]
            t += ["<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in _cells(r)) + "</tr>"
                  for r in body]
            out.append("".join(t) + "</tbody></table>")
            continue
        if st.startswith("- "):
            flush()
            items = []
            while i < len(lines) and lines[i].strip().startswith("- "):
                items.append(lines[i].strip()[2:])
                i += 1
            out.append("<ul>" + "".join(f"<li>{_inline(x)}</li>" for x in items) + "</ul>")
            continue
        para.append(st)
        i += 1
    flush()
    return "\n".join(out)


def split_sections(text: str) -> list[tuple[str, str]]:
    """``text`` cut at its ``## `` headings: [(heading, Markdown of the section)], the part
    before the first one with heading ``""``."""
    out: list[tuple[str, list[str]]] = [("", [])]
    for line in text.splitlines():
        if line.startswith("## "):
            out.append((line[3:].strip(), [line]))
        else:
            out[-1][1].append(line)
    return [(h, "\n".join(b)) for h, b in out]
