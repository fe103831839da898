"""Copy the measured tables (the fragments under docs/, written by the scripts that measure
them) into the pages that show them: README.md and every docs/*.md page with a
<!-- BEGIN name --> / <!-- END name --> pair, where `name` is the fragment's path under docs/
without `.md` ("robot/sessions" -> docs/robot/sessions.md). Relative links in a fragment are
written relative to the fragment's folder and rebased onto the page's. Idempotent.

    python scripts/fill_docs.py
"""

import os
import re
from pathlib import Path

MARK = re.compile(r"(<!-- BEGIN (\S+) -->)(.*?)(<!-- END \2 -->)", re.S)
LINK = re.compile(r"(\]\()([^)\s]+)(\))")


def rebase(text: str, src_dir: Path, page_dir: Path) -> str:
    """Rewrite the relative markdown links of ``text`` (relative to ``src_dir``) for ``page_dir``."""

    def one(m: re.Match) -> str:
        target = m.group(2)
        if re.match(r"^[a-z]+://|^mailto:|^#", target):
            return m.group(0)
        path, hashmark, anchor = target.partition("#")
        new = os.path.relpath(src_dir / path, page_dir)
        return f"{m.group(1)}{new}{hashmark}{anchor}{m.group(3)}"

    return LINK.sub(one, text)


def fill(page: Path) -> bool:
    text = page.read_text()

    def body(m: re.Match) -> str:
        src = Path("docs") / f"{m.group(2)}.md"
        if not src.exists() or src.resolve() == page.resolve():
            return m.group(0)
        fragment = rebase(src.read_text().strip(), src.parent, page.parent)
        return f"{m.group(1)}\n{fragment}\n{m.group(4)}"

    new = MARK.sub(body, text)
    if new != text:
        page.write_text(new)
    return new != text


if __name__ == "__main__":
    pages = [Path("README.md"), *sorted(Path("docs").rglob("*.md"))]
    changed = [str(p) for p in pages if "<!-- BEGIN " in p.read_text() and fill(p)]
    print("filled:", ", ".join(changed) or "nothing changed")
