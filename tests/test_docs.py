"""The documentation stands alone and matches the code: links between docs resolve, nothing
cites a document outside the repository, every signal is explained for one's own actuator, the
Python range of the README is pyproject's, and the CLI's help mentions every command."""

from __future__ import annotations

import re
import tomllib

import pytest
from conftest import ROOT, run_cli

from dea_ic_cli.sim.trace import SIGNALS

DOCS = ROOT / "docs"
PAGES = sorted(DOCS.glob("*.md")) + [ROOT / "README.md"]
GENERATED = {"summary.md"}
"""Files the tool writes (results/summary.md), named by the docs but not part of them."""


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_links_resolve_and_nothing_outside_the_repository_is_cited(page):
    text = page.read_text(encoding="utf-8")
    assert "/work/" not in text and "../paper/" not in text
    for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text):
        if "://" in target:
            continue
        assert (page.parent / target).exists(), f"{page.name}: link to {target}"
    for name in set(re.findall(r"\b([\w-]+\.md)\b", text)) - GENERATED:  # every .md named is in the repository
        assert (DOCS / name).exists() or (ROOT / name).exists(), f"{page.name} names {name}"


def test_every_signal_is_explained_for_ones_own_actuator():
    text = (DOCS / "own-actuator.md").read_text(encoding="utf-8")
    table = text[text.index("| signal | unit | rig mode | ideal mode |"):]
    rows = [ln for ln in table.splitlines() if ln.startswith("| `")]
    named = {n for ln in rows for n in re.findall(r"`(\w+)`", ln.split("|")[1])}
    assert named == set(SIGNALS)
    for ln in rows:
        names = re.findall(r"`(\w+)`", ln.split("|")[1])
        units = [u.strip() for u in ln.split("|")[2].split(",")]
        assert units == [SIGNALS[n][0] for n in names], ln


def test_the_readme_python_range_is_pyprojects():
    req = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["requires-python"]
    assert req == ">=3.11,<3.14"
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert "Python 3.11, 3.12 or 3.13" in readme and req in readme


def test_the_cli_doc_lists_every_command(tmp_path):
    text = (DOCS / "cli.md").read_text(encoding="utf-8")
    help_text = run_cli(["--help"], tmp_path).out
    commands = re.findall(r"^  (\w+)  ", help_text.split("Commands:")[1], flags=re.M)
    assert {"validate", "statics", "design", "verify", "simulate", "report", "batch", "montecarlo", "sweep"} <= set(commands)
    for c in commands:
        assert f"`dea-ic {c}" in text, c
