"""Regenerate the key tables of docs/spec.md from the spec dataclasses (``make docs``)."""

from pathlib import Path

from dea_ic_cli.spec import schema_markdown

BEGIN, END = "<!-- schema:begin", "<!-- schema:end -->"


def render(text: str) -> str:
    head, rest = text.split(BEGIN, 1)
    marker_line, _ = rest.split("\n", 1)
    tail = rest.split(END, 1)[1] if END in rest else "\n"
    return f"{head}{BEGIN}{marker_line}\n\n{schema_markdown()}\n{END}{tail}"


if __name__ == "__main__":
    p = Path(__file__).with_name("spec.md")
    p.write_text(render(p.read_text()))
    print(f"wrote {p}")
