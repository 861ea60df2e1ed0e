"""The README's first screen and CI must not drift apart, and the front page and the pages
under docs/ must hold together: short front page, every page reachable from it, no dead
relative link, no stale import in an example, and every docs section a test cites as the
place of its claim still there."""

from __future__ import annotations

import importlib
import re
from pathlib import Path

import pytest

from sitl_helpers import ROOT

README = ROOT / "README.md"
PAGES = sorted((ROOT / "docs").glob("*.md"))
FRONT_PAGE_MAX_LINES = 200

FENCE = re.compile(r"^```.*?^```", re.S | re.M)
CODE_SPAN = re.compile(r"`[^`\n]*`")
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
HEADING = re.compile(r"^#{1,6}\s+(.*?)\s*#*\s*$", re.M)


def _readme_commands() -> list[str]:
    text = README.read_text()
    first_block = re.search(r"```sh\n(.*?)```", text, re.S).group(1)
    return [ln for ln in first_block.splitlines() if ln.strip() and not ln.startswith("#")]


def test_readme_first_screen_has_the_install_and_fly_and_the_test_command():
    install_and_fly, test = _readme_commands()
    assert "pip install ." in install_and_fly and install_and_fly.endswith("arc-sitl run")
    assert "pytest" in test
    head = README.read_text().splitlines()[:25]
    assert any("arc-sitl run" in ln for ln in head) and any("pytest" in ln for ln in head)


def test_ci_runs_the_readme_commands_verbatim():
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    for cmd in _readme_commands():
        assert cmd in ci


def test_front_page_is_at_most_200_lines():
    n = len(README.read_text().splitlines())
    assert n <= FRONT_PAGE_MAX_LINES, f"README.md has {n} lines; move detail to docs/"


def _prose(text: str) -> str:
    """The text outside code blocks and code spans, where a link is a link."""
    return CODE_SPAN.sub("", FENCE.sub("", text))


def links(path: Path) -> list[str]:
    return LINK.findall(_prose(path.read_text()))


def slug(heading: str) -> str:
    """The anchor GitHub gives a heading: lower case, punctuation dropped, spaces to dashes."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link keeps its text
    text = re.sub(r"[^\w\- ]", "", text.lower())
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    for heading in HEADING.findall(FENCE.sub("", path.read_text())):
        s = slug(heading)
        n = seen.get(s, 0)
        seen[s] = n + 1
        out.add(s if n == 0 else f"{s}-{n}")
    return out


def test_slug_follows_github():
    assert slug("What is in a log: `arc-sitl info`") == "what-is-in-a-log-arc-sitl-info"
    assert slug("Dependencies, and why each one") == "dependencies-and-why-each-one"
    assert slug("The thesis's controller study") == "the-thesiss-controller-study"


def test_link_finder_sees_links_and_images_but_not_code():
    page = "[a](x.md) ![b](y.png#z) `[c](code.md)`\n```\n[d](block.md)\n```\n[e](https://e)\n"
    assert LINK.findall(_prose(page)) == ["x.md", "y.png#z", "https://e"]


@pytest.mark.parametrize("page", [README, *PAGES], ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_points_to_a_file_that_exists(page):
    dead = []
    for target in links(page):
        if re.match(r"[a-z][a-z0-9+.-]*:", target):  # https:, mailto:
            continue
        file_part, _, fragment = target.partition("#")
        dest = (page.parent / file_part).resolve() if file_part else page
        if not dest.exists():
            dead.append(f"{target}: no such file")
        elif fragment and dest.suffix == ".md" and fragment not in anchors(dest):
            dead.append(f"{target}: no heading #{fragment} in {dest.relative_to(ROOT)}")
    assert not dead, f"dead links in {page.relative_to(ROOT)}:\n" + "\n".join(dead)


def test_every_docs_page_is_linked_from_the_front_page():
    linked = {(ROOT / t.partition("#")[0]).resolve() for t in links(README)}
    unlinked = [p.name for p in PAGES if p.resolve() not in linked]
    assert not unlinked, f"docs pages the front page does not link: {unlinked}"


def _example_imports() -> list[tuple[str, str, str]]:
    found = []
    for page in [README, *PAGES]:
        for block in re.findall(r"^```python\n(.*?)^```", page.read_text(), re.S | re.M):
            for module, names in re.findall(r"^from ((?:bridge|flightsw|plant_server)\S*) "
                                            r"import (.+)$", block, re.M):
                for name in names.split(","):
                    found.append((page.name, module, name.strip()))
    return found


def test_docs_examples_import_what_exists():
    assert _example_imports(), "no Python example found: the check has nothing to check"
    missing = []
    for page, module, name in _example_imports():
        try:
            ok = hasattr(importlib.import_module(module), name)
        except ImportError:
            ok = False
        if not ok:
            missing.append(f"{page}: from {module} import {name}")
    assert not missing, "examples import what the code does not have:\n" + "\n".join(missing)


SECTION_REF = re.compile(r'(docs/[\w-]+\.md),[\s#]+((?:"[^"]+"(?:[\s#]+and[\s#]+)?)+)')


def _section_refs() -> list[tuple[str, str, str]]:
    refs = []
    for test in sorted((ROOT / "tests").glob("*.py")):
        for page, names in SECTION_REF.findall(test.read_text()):
            for name in re.findall(r'"([^"]+)"', names):
                refs.append((test.name, page, re.sub(r"[\s#]+", " ", name)))
    return refs


def test_tests_cite_docs_sections_that_exist():
    refs = _section_refs()
    assert refs, "no test cites a docs section: the check has nothing to check"
    stale = [f"{t}: {page}, {name!r}" for t, page, name in refs
             if not (ROOT / page).exists() or slug(name) not in anchors(ROOT / page)]
    assert not stale, "tests cite docs sections that are not there:\n" + "\n".join(stale)
