"""Copy the measured tables from docs/*.md into README.md between <!-- BEGIN x --> / <!-- END x -->
markers (idempotent): the README always shows what the scripts last measured."""

import re
from pathlib import Path

readme = Path("README.md")
text = readme.read_text()
for m in re.finditer(r"<!-- BEGIN (\S+) -->", text):
    name = m.group(1)
    src = Path("docs") / f"{name}.md"  # "robot/session" -> docs/robot/session.md
    if not src.exists():
        continue
    body = src.read_text().strip()
    text = re.sub(
        rf"(<!-- BEGIN {re.escape(name)} -->)(.*?)(<!-- END {re.escape(name)} -->)",
        lambda mm, b=body: f"{mm.group(1)}\n{b}\n{mm.group(3)}",
        text,
        flags=re.S,
    )
readme.write_text(text)
