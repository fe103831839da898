"""The committed record of one deployment: its summary and one line per trial.

    python scripts/robot_trials.py DEPLOY_DIR DEST      # writes DEST.json and DEST.jsonl

``DEST.json`` is the deployment's ``deploy.json``; ``DEST.jsonl`` holds, for each trial, the
scene it faced (the trial seed and the episode index: the simulated operator draws episode i's
scene from those two alone), its outcome, the waypoints it ran and the latency window the
deployment observed, taken from the ``label`` events of ``deploy.jsonl`` (whose per-chunk events
are too many to commit). The paired tables of docs/robot/sessions.md recompute from these.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path


def trials(deploy_dir: Path) -> list[dict]:
    seed = json.loads((deploy_dir / "deploy.json").read_text()).get("seed")
    out = []
    for line in (deploy_dir / "deploy.jsonl").read_text().splitlines():
        try:
            r = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line cut by a kill
        if r.get("event") == "label":
            out.append(
                {
                    "trial": int(r["episode"]),
                    "scene": {"trial_seed": seed, "episode": int(r["episode"])},
                    "outcome": r["outcome"],
                    "waypoints": r.get("waypoints"),
                    "latency_window_s": r.get("latency_window_s"),
                }
            )
    return out


def main(deploy_dir: Path, dest: Path) -> None:
    dest.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(deploy_dir / "deploy.json", dest.with_name(dest.name + ".json"))
    rows = trials(deploy_dir)
    dest.with_name(dest.name + ".jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit("usage: python scripts/robot_trials.py DEPLOY_DIR DEST")
    main(Path(sys.argv[1]), Path(sys.argv[2]))
