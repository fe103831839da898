"""Break the code on purpose and check that the tests written for it fail.

Each mutation replaces one snippet of a source file (the "deliberately broken copy"), runs the
tests that claim to cover it, and restores the file. A mutation whose tests still pass is a
test that cannot fail. The table goes to docs/mutation_check.md.

    .venv/bin/python scripts/mutation_check.py [NAME ...]
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# name: (file, original snippet, broken snippet, tests)
MUTATIONS: dict[str, tuple[str, str, str, list[str]]] = {
    "log-pi-in-the-scaled-box": (
        "src/pss/rl/networks.py",
        "logp = logp - (2 * (math.log(2) - u - F.softplus(-2 * u))).sum(-1)",
        "logp = logp - (2 * (math.log(2) - u - F.softplus(-2 * u))).sum(-1) - self.act_dim * math.log(self.bound)",
        [
            "tests/rl/test_sac.py::test_sample_log_prob_is_a_density_of_the_unit_box_action",
            "tests/rl/test_sac.py::test_log_prob_matches_sb3_squashed_gaussian",
            "tests/rl/test_sac.py::test_entropy_per_coordinate_is_the_same_at_every_width_and_bound",
        ],
    ),
    "no-entropy-in-the-backup": (
        "src/pss/rl/sac.py",
        "q_next = q_next - alpha * logp2",
        "q_next = q_next",
        ["tests/rl/test_sac.py::test_critic_target_subtracts_the_entropy_term_by_default"],
    ),
}


def run(name: str) -> tuple[str, str, float]:
    path, old, new, tests = MUTATIONS[name]
    f = ROOT / path
    src = f.read_text()
    if src.count(old) != 1:
        return name, f"snippet not found exactly once in {path}", 0.0
    t0 = time.time()
    try:
        f.write_text(src.replace(old, new))
        r = subprocess.run(
            [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *tests],
            cwd=ROOT,
            capture_output=True,
            text=True,
        )
    finally:
        f.write_text(src)
    verdict = "caught (tests fail)" if r.returncode != 0 else "MISSED (tests pass)"
    return name, verdict, time.time() - t0


def main() -> int:
    names = sys.argv[1:] or list(MUTATIONS)
    rows = [run(n) for n in names]
    lines = [
        "| mutation | file | tests | verdict |",
        "|---|---|---|---|",
    ]
    for name, verdict, secs in rows:
        path, _, _, tests = MUTATIONS[name]
        short = ", ".join(t.split("::")[-1] for t in tests)
        lines.append(f"| {name} | `{path}` | {short} | {verdict} ({secs:.0f} s) |")
    table = "\n".join(lines)
    print(table)
    if not sys.argv[1:]:
        (ROOT / "docs" / "mutation_check.md").write_text(
            "# Mutation check: each new test fails on a deliberately broken copy\n\n"
            "`.venv/bin/python scripts/mutation_check.py` patches one snippet per row, runs the "
            "tests that claim to cover it, and restores the file.\n\n" + table + "\n"
        )
    return 0 if all(v.startswith("caught") for _, v, _ in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
