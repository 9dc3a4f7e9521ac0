"""report.html from report.md: the same sections (header, caveats, tables, plots), styled, with
the links of the markdown (a scenario's replay in the run viewer) kept. A small converter for
the markdown ``reports/cli.py`` writes (headings, paragraphs, pipe tables, images, links), so
the report needs no markdown package."""

from __future__ import annotations

import html
import re

STYLE = """
body { font: 14px/1.45 system-ui, sans-serif; margin: 24px auto; max-width: 1200px; padding: 0 16px;
       color: #222; }
h1 { font-size: 22px; margin: 0 0 8px; } h2 { font-size: 17px; margin: 22px 0 6px;
     border-bottom: 1px solid #ddd; padding-bottom: 2px; }
p { margin: 6px 0; } p.caveat { background: #fff6d6; border-left: 4px solid #e0b400; padding: 6px 10px; }
table { border-collapse: collapse; font-size: 12.5px; margin: 6px 0 10px; display: block; overflow-x: auto; }
th, td { border: 1px solid #ddd; padding: 3px 7px; text-align: right; white-space: nowrap; }
th { background: #f2f2f2; } td:first-child, th:first-child { text-align: left; }
tr:nth-child(even) td { background: #fafafa; }
img { max-width: 100%; border: 1px solid #eee; margin: 6px 0; }
a { color: #1a5fb4; }
"""
CAVEAT = re.compile(r"one scenario|single scenario|smoke|not a comparison|mixed", re.I)


def _inline(text: str) -> str:
    out, last = [], 0
    for match in re.finditer(r"(!?)\[([^\]]*)\]\(([^)\s]+)\)", text):
        out.append(html.escape(text[last:match.start()]))
        alt, url = html.escape(match.group(2)), html.escape(match.group(3), quote=True)
        out.append(f"<img src=\"{url}\" alt=\"{alt}\">" if match.group(1) else f"<a href=\"{url}\">{alt}</a>")
        last = match.end()
    out.append(html.escape(text[last:]))
    return re.sub(r"\*\*(.+?)\*\*", r"<b>\1</b>", "".join(out))


def _cells(line: str) -> list[str]:
    cells = re.split(r"(?<!\\)\|", line.strip().strip("|"))
    return [c.strip().replace("\\|", "|") for c in cells]


def markdown_to_html(markdown: str, title: str = "Closed-loop report") -> str:
    body, paragraph, lines = [], [], markdown.splitlines()

    def flush():
        if paragraph:
            text = "<br>".join(_inline(p.rstrip()) for p in paragraph)
            css = " class='caveat'" if CAVEAT.search(" ".join(paragraph)) else ""
            body.append(f"<p{css}>{text}</p>")
            paragraph.clear()

    i = 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("#"):
            flush()
            level = len(line) - len(line.lstrip("#"))
            body.append(f"<h{level}>{_inline(line[level:].strip())}</h{level}>")
        elif line.startswith("|"):
            flush()
            rows = []
            while i < len(lines) and lines[i].startswith("|"):
                rows.append(_cells(lines[i]))
                i += 1
            head, rest = rows[0], [r for r in rows[1:] if not all(set(c) <= {"-", ":"} for c in r)]
            heads = "".join(f"<th>{_inline(c)}</th>" for c in head)
            table = [f"<table><thead><tr>{heads}</tr></thead><tbody>"]
            table += ["<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>" for r in rest]
            body.append("".join(table) + "</tbody></table>")
            continue
        elif not line.strip():
            flush()
        else:
            paragraph.append(line)
        i += 1
    flush()
    return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
            f"<style>{STYLE}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")
