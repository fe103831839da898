"""The README and the docs pages link only to files that exist in the repository."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
LINK = re.compile(r"\]\(([^)\s]+)\)")


def local_targets(page: Path) -> list[str]:
    """Relative link targets of a markdown page, without their #anchors."""
    out = []
    for target in LINK.findall(page.read_text()):
        if re.match(r"^[a-z]+://|^mailto:|^#", target):
            continue
        out.append(target.split("#", 1)[0])
    return [t for t in out if t]


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_every_relative_link_resolves(page):
    missing = [t for t in local_targets(page) if not (page.parent / t).exists()]
    assert not missing, f"{page.relative_to(ROOT)} links to missing files: {missing}"


def test_the_link_pattern_finds_links():
    # a check that finds no links would pass on any page
    assert local_targets(ROOT / "README.md"), "no relative links found in the README"


def _fill_docs():
    import importlib.util

    spec = importlib.util.spec_from_file_location("fill_docs", ROOT / "scripts" / "fill_docs.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_a_fragment_s_links_are_rebased_onto_the_page():
    rebase = _fill_docs().rebase
    text = "see [r](robot.md#measured), ![t](robot/timing.png), [w](https://x.org/a.md), [h](#top)"
    assert rebase(text, Path("docs"), Path(".")) == (
        "see [r](docs/robot.md#measured), ![t](docs/robot/timing.png), "
        "[w](https://x.org/a.md), [h](#top)"
    )
    # a docs/robot/ fragment on a docs/ page, and on a page in its own folder
    assert rebase("[j](timing.json)", Path("docs/robot"), Path("docs")) == "[j](robot/timing.json)"
    assert rebase("[j](timing.json)", Path("docs/robot"), Path("docs/robot")) == "[j](timing.json)"
    assert rebase("[u](../README.md)", Path("docs"), Path(".")) == "[u](README.md)"
