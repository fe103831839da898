"""docs/robot/visual.md from the committed records of scripts/visual_session.sh
(docs/robot/visual/s<SEED>/): robot sessions on the built-in visual Fetch flow base.

    python scripts/visual_sessions_table.py docs/robot/visual > docs/robot/visual.md

Per session seed, the frozen base and the adapted policy faced the same scenes (trial seed
7 + seed), so they are paired by scene, with the exact McNemar test. Over seeds, the adapted −
frozen difference has a paired Student-t interval (n = seeds); pooled over all scenes (each
seed's scenes are its own), the McNemar test counts every discordant scene once. The verdict is
computed from the interval and the pooled p (scripts/robot_sessions_table.py's rule).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from robot_sessions_table import ALPHA, interval_text, mcnemar, rate, verdict

from pss.utils.stats import paired_t


def outcomes(path: Path) -> dict[int, bool]:
    """Episode -> success, from a committed ``*-labels.jsonl`` (a deployment's label events)."""
    return {
        int(r["episode"]): r["outcome"] == "success"
        for r in map(json.loads, path.read_text().splitlines())
    }


def main(root: Path) -> str:
    seeds = sorted(int(d.name[1:]) for d in root.glob("s*") if d.is_dir() and d.name[1:].isdigit())
    if not seeds:
        raise SystemExit(f"{root} holds no s<SEED> folders")
    rows, diffs = [], []
    pooled: dict[str, dict] = {"base": {}, "on": {}, "off": {}}
    first = root / f"s{seeds[0]}"
    cfg = json.loads((first / "config.json").read_text())
    dep = json.loads((first / "deploy-base-aggregate.json").read_text())
    for s in seeds:
        d = root / f"s{s}"
        base = outcomes(d / "deploy-base-aggregate-labels.jsonl")
        on = outcomes(d / "deploy-aggregate-labels.jsonl")
        off = outcomes(d / "deploy-no-aggregate-labels.jsonl")
        tim = json.loads((d / "timing.json").read_text())
        n, oa, ob, p = mcnemar(on, base)
        both = set(on) & set(base)
        diff = (sum(on[i] for i in both) - sum(base[i] for i in both)) / max(n, 1)
        diffs.append(diff)
        rows.append(
            f"| {s} | {tim['successes']}/{tim['episodes']} | {rate(base)} | "
            f"{rate(on)} | {rate(off)} | {diff:+.2f} | {oa} / {ob} | {p:.3g} | "
            f"{tim['wall_s'] / 3600:.2f} h |"
        )
        for key, o in (("base", base), ("on", on), ("off", off)):
            pooled[key].update({(s, i): v for i, v in o.items()})
    m, lo, hi, p_t = paired_t(diffs)
    n_all, oa, ob, p_all = mcnemar(pooled["on"], pooled["base"])
    n_agg, ga, gb, p_agg = mcnemar(pooled["on"], pooled["off"])
    t, r = cfg["train"], cfg["robot"]
    interval = interval_text(m, lo, hi, p_t, len(seeds))
    out = [
        f"Simulated Fetch pick-and-place robot with its camera (`external_camera_0`, "
        f"{cfg['generator'].get('horizon', '?')}-action chunks), the built-in visual "
        f"{t['family']} base (64×64 frames and proprioception, never the block's state), SAC + "
        f"PSS (k = {t['k']}) on the state and the base's frozen image features "
        f"(`{t['name']}`), {r['waypoints_per_block']}-waypoint blocks, {r['episodes']} training "
        f"episodes a session (warm-up {r['warmup_blocks']} blocks), "
        f"{1e3 * dep['latency_s']:.0f} ± 50 ms latency on a {dep['clock']} clock; then "
        f"{dep['episodes']} asynchronous trials per policy. Session seeds "
        f"{', '.join(map(str, seeds))}; seed S's trials face the scenes of trial seed 7 + S.",
        "",
        "| seed | training successes | frozen base (aggregation on) | adapted (on) | adapted (off) "
        "| adapted − frozen | scenes only adapted / only frozen | McNemar p | session (virtual clock) |",
        "|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        f"Success rates with Wilson 95 % intervals (n = {dep['episodes']} trials each). Over seeds, "
        f"adapted − frozen (aggregation on) = {interval}. Pooled over the {n_all} scenes: frozen "
        f"{rate(pooled['base'])}, adapted {rate(pooled['on'])}; {oa} scenes only the adapted "
        f"policy solved, {ob} only the frozen base, exact McNemar p = {p_all:.3g}. Verdict "
        f"(interval over seeds and pooled McNemar at {ALPHA}): **{verdict(lo, hi, p_all)}**.",
        "",
        f"Temporal aggregation, adapted policy, pooled over {n_agg} scenes: on {rate(pooled['on'])}, "
        f"off {rate(pooled['off'])}; {ga} scenes only on solved, {gb} only off, McNemar p = "
        f"{p_agg:.3g}.",
        "",
    ]
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python scripts/visual_sessions_table.py SESSIONS_DIR")
    sys.stdout.write(main(Path(sys.argv[1])))
