"""A self-contained HTML page (inline CSS, plots embedded as base64 PNG) from Markdown-like blocks."""

from __future__ import annotations

import base64
import html

CSS = """
body { font-family: system-ui, -apple-system, 'Segoe UI', sans-serif; margin: 2em auto; max-width: 1100px;
       color: #222; line-height: 1.4; padding: 0 1em; }
h1 { font-size: 1.6em; border-bottom: 2px solid #446; padding-bottom: .2em; }
h2 { font-size: 1.25em; margin-top: 1.6em; color: #335; }
table { border-collapse: collapse; margin: .6em 0 1em 0; font-variant-numeric: tabular-nums; }
th, td { border: 1px solid #bbc; padding: .25em .7em; text-align: right; }
th { background: #eef; } td:first-child, th:first-child { text-align: left; }
caption { caption-side: top; text-align: left; font-weight: 600; padding-bottom: .3em; }
img { max-width: 100%; border: 1px solid #ddd; margin: .4em 0; }
.note { color: #555; font-size: .92em; } .warn { color: #a30; }
.side { display: flex; gap: 2em; flex-wrap: wrap; }
"""


def table(caption: str, header: list[str], rows: list[list[str]]) -> str:
    """An HTML table; cells are escaped text."""
    h = "".join(f"<th>{html.escape(c)}</th>" for c in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><caption>{html.escape(caption)}</caption><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>"


def markdown_table(head: list[str], rows: list[list[str]]) -> str:
    """The Markdown counterpart of :func:`table`: a header row, its rule and one line per row."""
    return ("| " + " | ".join(head) + " |\n|" + "---|" * len(head) + "\n"
            + "".join("| " + " | ".join(str(c) for c in r) + " |\n" for r in rows))


def image(png: bytes, alt: str) -> str:
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{base64.b64encode(png).decode()}">'


def paragraph(text: str, cls: str = "") -> str:
    c = f' class="{cls}"' if cls else ""
    return f"<p{c}>{html.escape(text)}</p>"


def page(title: str, parts: list[str]) -> str:
    return (f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{html.escape(title)}</title>"
            f"<style>{CSS}</style></head><body><h1>{html.escape(title)}</h1>\n" + "\n".join(parts)
            + "\n</body></html>\n")
