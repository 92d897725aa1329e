"""Regenerate the generated tables of the docs from the declarations (``make docs``): the layout
tables of docs/hdf5.md (dataclass field declarations) and the table of check kinds of
docs/design.md (``dea_ic_cli.design.checks.KINDS``)."""

from pathlib import Path

from dea_ic_cli.design.checks import KINDS
from dea_ic_cli.io.hdf5 import layout_markdown

BEGIN, END = "<!-- layout:begin", "<!-- layout:end -->"
KINDS_BEGIN, KINDS_END = "<!-- kinds:begin", "<!-- kinds:end -->"


def _between(text: str, begin: str, end: str, body: str) -> str:
    head, rest = text.split(begin, 1)
    marker_line, _ = rest.split("\n", 1)
    tail = rest.split(end, 1)[1] if end in rest else "\n"
    return f"{head}{begin}{marker_line}\n\n{body}\n{end}{tail}"


def render(text: str) -> str:
    """docs/hdf5.md with its layout tables regenerated."""
    return _between(text, BEGIN, END, layout_markdown())


def kinds_markdown() -> str:
    rows = ["| kind (stored) | label | unit | passes when value | limit | group | equation |",
            "|---|---|---|---|---|---|---|"]
    for kind, k in KINDS.items():
        rows.append(f"| `{kind.value}` | {k.label.replace('|', chr(92) + '|')} | {k.unit} | {k.relation.value} limit "
                    f"| {k.limit} | {k.group.value} | {k.equation} |")
    return "\n".join(rows) + "\n"


def render_design(text: str) -> str:
    """docs/design.md with its table of check kinds regenerated."""
    return _between(text, KINDS_BEGIN, KINDS_END, kinds_markdown())


if __name__ == "__main__":
    for name, fn in (("hdf5.md", render), ("design.md", render_design)):
        p = Path(__file__).with_name(name)
        p.write_text(fn(p.read_text()))
        print(f"wrote {p}")
