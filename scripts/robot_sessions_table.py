"""docs/robot/sessions.md from the committed records of scripts/robot_session.sh
(docs/robot/sessions/s<SEED>/ and the overlap comparison beside them).

    python scripts/robot_sessions_table.py docs/robot/sessions > docs/robot/sessions.md

Per session seed, every deployment faced the same scenes (trial seed 100 + seed), so frozen vs
adapted is paired by scene, with the exact McNemar test. Over seeds, the adapted − frozen
success difference has a paired Student-t interval (n = seeds); pooled over all scenes (each
seed's scenes are its own), the McNemar test counts every discordant scene once. Verdicts are
computed from the intervals and p-values below, not written.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from pss.experiments.report.stats import sign_test
from pss.utils.stats import paired_t, wilson_interval

ALPHA = 0.05


def outcomes(path: Path) -> dict[int, bool]:
    """Trial -> success, from a committed ``*.jsonl`` of scripts/robot_trials.py."""
    return {
        int(r["trial"]): r["outcome"] == "success"
        for r in map(json.loads, path.read_text().splitlines())
    }


def mcnemar(a: dict[int, bool], b: dict[int, bool]) -> tuple[int, int, int, float]:
    """``(scenes, only a, only b, exact McNemar p)`` on the scenes both faced."""
    scenes = sorted(set(a) & set(b))
    only_a = sum(a[i] and not b[i] for i in scenes)
    only_b = sum(b[i] and not a[i] for i in scenes)
    return len(scenes), only_a, only_b, sign_test(only_a, only_b)


def rate(o: dict[int, bool]) -> str:
    s, n = sum(o.values()), len(o)
    lo, hi = wilson_interval(s, n)
    return f"{s}/{n} = {s / max(n, 1):.2f} [{lo:.2f}, {hi:.2f}]"


def verdict(lo: float, hi: float, p: float) -> str:
    if not (lo == lo and hi == hi):  # NaN: one seed
        return "too few seeds for an interval"
    if lo > 0 and p < ALPHA:
        return "adapted above frozen"
    if hi < 0 and p < ALPHA:
        return "adapted below frozen"
    return "not distinguishable"


def interval_text(m: float, lo: float, hi: float, p_t: float, n: int) -> str:
    """The over-seeds difference as the tables state it (``paired_t``'s output, ``n`` seeds)."""
    if lo != lo:  # NaN: one seed
        return f"{m:+.3f} (n = {n} seed: no interval)"
    if p_t != p_t:  # every seed moved by the same amount: no t statistic
        return f"{m:+.3f} on every one of the n = {n} seeds (no spread, no t test)"
    return f"{m:+.3f} [{lo:+.3f}, {hi:+.3f}] (paired t 95 %, n = {n} seeds; p = {p_t:.3g})"


def main(root: Path) -> str:
    seeds = sorted(int(d.name[1:]) for d in root.glob("s*") if d.is_dir() and d.name[1:].isdigit())
    if not seeds:
        raise SystemExit(f"{root} holds no s<SEED> folders")
    rows, pooled, diffs = [], {"base": {}, "on": {}, "off": {}, "ctrl": {}}, []
    first = root / f"s{seeds[0]}"
    cfg = json.loads((first / "config-overlap.json").read_text())
    dep = json.loads((first / "deploy-base-aggregate.json").read_text())
    tim = json.loads((first / "timing-overlap.json").read_text())
    for s in seeds:
        d = root / f"s{s}"
        base = outcomes(d / "deploy-base-aggregate.jsonl")
        on = outcomes(d / "deploy-overlap-aggregate.jsonl")
        off = outcomes(d / "deploy-overlap-no-aggregate.jsonl")
        ctrl = outcomes(d / "deploy-no-overlap-aggregate.jsonl")
        n, oa, ob, p = mcnemar(on, base)
        same = sum(on[i] == ctrl[i] for i in set(on) & set(ctrl))
        diff = (sum(on.values()) - sum(base.values())) / max(len(base), 1)
        diffs.append(diff)
        rows.append(
            f"| {s} | {rate(base)} | {rate(on)} | {rate(off)} | {rate(ctrl)} | {same}/{len(on)} | "
            f"{diff:+.2f} | {oa} / {ob} | {p:.3g} |"
        )
        for key, o in (("base", base), ("on", on), ("off", off), ("ctrl", ctrl)):
            pooled[key].update({(s, i): v for i, v in o.items()})
    m, lo, hi, p_t = paired_t(diffs)
    n_all, oa, ob, p_all = mcnemar(pooled["on"], pooled["base"])
    n_agg, ga, gb, p_agg = mcnemar(pooled["on"], pooled["off"])
    t = cfg["train"]
    episodes = cfg["robot"]["episodes"]
    warm = cfg["robot"]["warmup_blocks"]
    H = cfg["generator"].get("horizon", "?")
    interval = interval_text(m, lo, hi, p_t, len(seeds))
    out = [
        f"Simulated Fetch pick-and-place robot, built-in {t['family']} base with chunks of H = {H}, "
        f"{cfg['robot']['waypoints_per_block']}-waypoint training blocks, {episodes} training "
        f"episodes per session (warm-up {warm} blocks), SAC + PSS (k = {t['k']}); then "
        f"{dep['episodes']} asynchronous trials per policy at {1e3 * dep['latency_s']:.0f} ± 50 ms "
        f"latency, {1e3 * dep['waypoint_s']:.0f} ms waypoints ({dep['clock']} clock). Session "
        f"seeds {', '.join(map(str, seeds))}; seed S's trials face the scenes of trial seed "
        "100 + S, the same for each of its policies.",
        "",
        "| seed | frozen base (aggregation on) | adapted, overlap (on) | adapted, overlap (off) | "
        "adapted, no-overlap control (on) | same outcome, overlap vs control | adapted − frozen | "
        "scenes only adapted / only frozen | McNemar p |",
        "|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        f"Success rates with Wilson 95 % intervals (n = {dep['episodes']} trials each). Over seeds, "
        f"adapted − frozen (aggregation on) = {interval}. Pooled over the {n_all} scenes: frozen "
        f"{rate(pooled['base'])}, adapted {rate(pooled['on'])}; {oa} scenes only the adapted "
        f"policy solved, {ob} only the frozen base, exact McNemar p = {p_all:.3g}. Verdict "
        f"(interval over seeds and pooled McNemar at {ALPHA}): "
        f"**{verdict(lo, hi, p_all)}**.",
        "",
        f"Temporal aggregation, adapted policy, pooled over {n_agg} scenes: on {rate(pooled['on'])}, "
        f"off {rate(pooled['off'])}; {ga} scenes only on solved, {gb} only off, McNemar p = "
        f"{p_agg:.3g}.",
        "",
        f"Session timing (seed {seeds[0]}, overlap): {tim['episodes']} episodes, "
        f"{tim['queries']:,} training queries, {tim['wall_s'] / 3600:.2f} h on the virtual clock, "
        f"of which interaction {tim['interaction_s'] / 3600:.2f} h and reset + learning "
        f"{tim['reset_and_learning_s'] / 3600:.2f} h.",
        "",
    ]
    cmp = root / "timing_comparison.md"
    if cmp.exists():
        out.append(cmp.read_text().rstrip("\n"))
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python scripts/robot_sessions_table.py SESSIONS_DIR")
    sys.stdout.write(main(Path(sys.argv[1])))
