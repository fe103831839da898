"""Copy the measured tables (the fragments under docs/, written by the scripts that measure
them) into the pages that show them: README.md and every docs/*.md page with a
<!-- BEGIN name --> / <!-- END name --> pair, where `name` is the fragment's path under docs/
without `.md` ("robot/session" -> docs/robot/session.md). Idempotent.

    python scripts/fill_docs.py
"""

import re
from pathlib import Path

MARK = re.compile(r"(<!-- BEGIN (\S+) -->)(.*?)(<!-- END \2 -->)", re.S)


def fill(page: Path) -> bool:
    text = page.read_text()

    def body(m: re.Match) -> str:
        src = Path("docs") / f"{m.group(2)}.md"
        if not src.exists() or src.resolve() == page.resolve():
            return m.group(0)
        return f"{m.group(1)}\n{src.read_text().strip()}\n{m.group(4)}"

    new = MARK.sub(body, text)
    if new != text:
        page.write_text(new)
    return new != text


if __name__ == "__main__":
    pages = [Path("README.md"), *sorted(Path("docs").rglob("*.md"))]
    changed = [str(p) for p in pages if "<!-- BEGIN " in p.read_text() and fill(p)]
    print("filled:", ", ".join(changed) or "nothing changed")
