"""Every committed report is well-formed GitHub-flavoured Markdown: each table row has its header's columns.

Truth: markdown-it-py's GFM table rule (the parser GitHub's renderer follows), not symheli's own
table writer: the cells of each row are split by the parser's own ``escapedSplit`` (a ``|`` not
escaped as ``\\|`` starts a new cell), and the count is compared with the header row's.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from markdown_it import MarkdownIt
from markdown_it.rules_block.table import escapedSplit

from symheli.markdown import table

ROOT = Path(__file__).resolve().parents[1]
REPORTS = sorted((ROOT / "reports").rglob("*.md"))


def _cells(line: str) -> list[str]:
    """The cells of a table line as the GFM table rule splits them (outer pipes dropped)."""
    s = line.strip()
    if s.startswith("|"):
        s = s[1:]
    if s.endswith("|") and not s.endswith("\\|"):
        s = s[:-1]
    return escapedSplit(s)


def table_row_counts(text: str) -> list[tuple[int, int, int]]:
    """(line number, header cells, row cells) of every body row of every table in ``text``."""
    md = MarkdownIt("commonmark").enable("table")
    lines = text.splitlines()
    out = []
    head = None
    in_head = False
    for tok in md.parse(text):
        if tok.type == "thead_open":
            in_head = True
        elif tok.type == "thead_close":
            in_head = False
        elif tok.type == "tr_open":
            n = len(_cells(lines[tok.map[0]]))
            if in_head:
                head = n
            else:
                out.append((tok.map[0] + 1, head, n))
    return out


def test_reports_exist():
    assert len(REPORTS) >= 8, REPORTS


@pytest.mark.parametrize("path", REPORTS, ids=[str(p.relative_to(ROOT)) for p in REPORTS])
def test_every_table_row_has_the_header_column_count(path: Path):
    rows = table_row_counts(path.read_text())
    bad = [(ln, h, n) for ln, h, n in rows if h != n]
    assert not bad, f"{path}: rows (line, header cells, row cells) {bad}"


def test_the_checker_catches_an_unescaped_pipe():
    """The failure this test guards against: an unescaped |x| in a cell shifts the row by two columns."""
    broken = "| quantity | sup |\n|---|---|\n| |W* − Ŵ| | 0.24 |\n"
    assert table_row_counts(broken) == [(3, 2, 4)]
    fixed = table(["quantity", "sup"], [["|W* − Ŵ|", "0.24"]])
    assert [(h, n) for _, h, n in table_row_counts(fixed)] == [(2, 2)]


def test_table_rejects_a_short_row():
    with pytest.raises(ValueError, match="1 cells; expected 2"):
        table(["a", "b"], [["x"]])


def test_rendered_cell_keeps_the_pipe_as_text():
    html = MarkdownIt("commonmark").enable("table").render(table(["q", "v"], [["|Ĥ| over the last half", "1"]]))
    assert "<td>|Ĥ| over the last half</td>" in html
