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


def test_verdict_words_follow_the_numbers():
    from symheli.markdown import Comparison, verdict_lines

    learned = Comparison("SOLA", 14.3, 304.0)
    lines = verdict_lines(learned, [Comparison("feedforward only", 1.18, 1.24), Comparison("LQR", 14.3, 20.0)],
                          "7 samples", "t = 0 s: Γ̂ = 0.")
    text = "\n".join(lines)
    assert len([ln for ln in lines if ln]) == 3
    assert "14.3× the optimal cost" in lines[0] and "worst 304" in lines[0]
    assert "worse than feedforward only (median J/J* = 1.18" in text and "as good as LQR" in text
    assert lines[-1] == "**Learning transient:** t = 0 s: Γ̂ = 0."
    near = verdict_lines(Comparison("SOLA", 1.001, 1.2, 0.9), [Comparison("ff", 1.2, 1.3, 0.1)], "Υ", "none.")
    assert "near-optimal" in near[0] and "90 % of samples within 1.05" in near[0] and "better than ff" in near[2]


@pytest.mark.parametrize(("x", "text"), [(2.03e-10, "≤ 3e-10"), (1e-10, "≤ 1e-10"), (9.6e-7, "≤ 1e-6"),
                                         (4.02e-07, "≤ 5e-7"), (0.0, "0"), (float("nan"), "—")])
def test_error_estimates_are_one_digit_upper_bounds(x, text):
    from symheli.cli.gap_report import _err

    assert _err(x) == text
    if x > 0:
        assert float(text[2:]) >= x
