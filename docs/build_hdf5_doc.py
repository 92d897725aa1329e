"""Regenerate the layout tables of docs/hdf5.md from the field declarations (``make docs``)."""

from pathlib import Path

from dea_ic_cli.io.hdf5 import layout_markdown

BEGIN, END = "<!-- layout:begin", "<!-- layout:end -->"


def render(text: str) -> str:
    head, rest = text.split(BEGIN, 1)
    marker_line, _ = rest.split("\n", 1)
    tail = rest.split(END, 1)[1] if END in rest else "\n"
    return f"{head}{BEGIN}{marker_line}\n\n{layout_markdown()}\n{END}{tail}"


if __name__ == "__main__":
    p = Path(__file__).with_name("hdf5.md")
    p.write_text(render(p.read_text()))
    print(f"wrote {p}")
