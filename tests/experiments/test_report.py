"""`pss report` on hand-made run and sweep folders: the tables hold the closed-form metrics of the
curves, missing and partial runs are marked, a single run gets its metrics and curve, and a
folder without runs gives one line."""

import csv
import json
import re
import shutil

import numpy as np
import pytest

from pss.cli import main
from pss.experiments.report import ReportArgs, build_report
from pss.experiments.report.stats import mean_interval
from pss.utils.common import write_json

pytest.importorskip("rliable", reason="needs the report extra (rliable)")

STEPS = [0, 3000, 6000, 9000, 12000, 15000, 18000, 21000, 24000, 27000, 30000]


def write_run(
    folder,
    seed,
    mode,
    rates,
    k=8,
    basis="top",
    sweep=None,
    done=True,
    base=0.45,
    total=30_000,
    adapt=None,
    wall=1.0,
    eval_every=3000,
    **train_fields,
):
    folder.mkdir(parents=True, exist_ok=True)
    train = {
        "task": "fetch-pick-place",
        "family": "diffusion",
        "mode": mode,
        "k": k,
        "basis": basis,
        "seed": seed,
        "total_env_steps": total,
        "eval_every": eval_every,
        "eval_at_start": True,
        "name": f"diffusion-fetch-pick-place-{mode}",
        **({"adapt": adapt} if adapt is not None else {}),
        **train_fields,
    }
    write_json(
        folder / "config.json", {"train": train, "checkpoint_hash": "abc123", "command": None}
    )
    with open(folder / "evals.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            [
                "env_steps",
                "success_rate",
                "n_episodes",
                "ci_low",
                "ci_high",
                "wall_s",
                "mean_length",
            ]
        )
        steps = STEPS if eval_every == 3000 else range(0, total + 1, eval_every)
        for s, r in zip(steps, rates, strict=False):
            w.writerow([s, r, 100, max(0, r - 0.1), min(1, r + 0.1), wall, 30])
    if base is not None:  # a run that did not evaluate the frozen base has no file
        write_json(folder / "base_eval.json", {"success_rate": base})
    if mode == "pss":
        e = np.cumsum(np.r_[0.6, 0.2, 0.1, 0.05, np.full(12, 0.05 / 12)])
        write_json(
            folder / "spectrum.json",
            {
                "energy": e.tolist(),
                "task": "fetch-pick-place",
                "family": "diffusion",
                "checkpoint_hash": "abc123",
                "N": 64,
            },
        )
    if done:
        write_json(folder / "done.json", {"run": folder.name})


PSS = [
    [0.4, 0.6, 0.8, 0.85, 0.9, 0.9, 0.92, 0.9, 0.95, 0.9, 0.93],
    [0.4, 0.5, 0.7, 0.82, 0.86, 0.88, 0.9, 0.91, 0.9, 0.92, 0.94],
    [0.45, 0.7, 0.85, 0.8, 0.9, 0.92, 0.7, 0.93, 0.95, 0.96, 0.9],
]
FULL = [
    [0.4, 0.5, 0.6, 0.7, 0.8, 0.82, 0.84, 0.86, 0.8, 0.85, 0.87],
    [0.45, 0.45, 0.55, 0.6, 0.7, 0.75, 0.8, 0.81, 0.83, 0.86, 0.88],
    [0.4, 0.5, 0.55, 0.65, 0.7, 0.72, 0.74, 0.78, 0.8, 0.79, 0.81],
]


@pytest.fixture()
def campaign(tmp_path):
    sw = tmp_path / "campaign" / "fetch-main"
    runs = []
    for seed in range(3):
        for mode, curves in (("full", FULL), ("pss", PSS)):
            rid = f"{'pss-top-k8' if mode == 'pss' else 'full'}-s{seed}"
            write_run(
                sw / rid,
                seed,
                mode,
                curves[seed],
                done=not (mode == "full" and seed == 2),
                base=0.4 + 0.05 * seed,
            )
            runs.append({"id": rid, "label": "PSS" if mode == "pss" else "full latent"})
    runs.append({"id": "pss-top-k8-s3", "label": "PSS"})  # listed, never run
    write_json(
        sw / "sweep.json",
        {"sweep": "fetch-main", "kind": "main", "seeds": [0, 1, 2, 3], "runs": runs},
    )
    return tmp_path / "campaign"


def _row(md, *starts):
    for line in md.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if cells[: len(starts)] == list(starts):
            return cells
    raise AssertionError(f"no row {starts}")


def test_tables_hold_the_closed_form_metrics(campaign, tmp_path):
    out = build_report(ReportArgs((campaign,), out=tmp_path / "rep", reps=500))
    md = (out / "report.md").read_text()
    pss_final = [np.mean(c[-5:]) for c in PSS]
    full_final = [np.mean(c[-5:]) for c in FULL]
    row = _row(md, "diffusion", "fetch-pick-place")
    assert row[2] == "30,000 env steps, 100-episode evaluations"
    # Table II: the mean over seeds of the last-five means, a t interval (3 seeds) said so
    m = re.match(
        r"([\d.]+) \[([\d.]+), ([\d.]+)\] \(t 95% CI, n=3\); range ([\d.]+)–([\d.]+)", row[4]
    )
    assert m, row[4]
    assert float(m.group(1)) == pytest.approx(np.mean(pss_final), abs=5e-4)
    half = 4.302653 * np.std(pss_final, ddof=1) / np.sqrt(3)
    assert float(m.group(2)) == pytest.approx(np.mean(pss_final) - half, abs=1e-3)
    assert float(m.group(4)) == pytest.approx(min(pss_final), abs=5e-4)  # the range, as a range
    assert row[3].startswith(f"{np.mean(full_final):.3f}") and "*" in row[3]  # full s2 partial
    d = np.subtract(pss_final, full_final)
    assert (
        row[5].startswith(f"PSS − full latent = {d.mean():+.3f}")
        and "paired t 95% CI, n=3" in row[5]
    )
    assert row[6] in ("confirmed", "not distinguishable")
    assert row[7] == "— (no paper run)" and row[8] == "0.450"  # the mean of the bases
    # per condition: stable-80 per seed (the third of three consecutive >= 0.8)
    claim = _row(
        md, "diffusion", "fetch-pick-place", "30,000 env steps, 100-episode evaluations", "PSS k=8"
    )
    assert claim[4] == "12,000, 15,000, 12,000"
    full_claim = _row(
        md,
        "diffusion",
        "fetch-pick-place",
        "30,000 env steps, 100-episode evaluations",
        "full latent",
    )
    assert full_claim[4] == "18,000, 24,000, never"
    assert full_claim[7] == "1"  # only full s2 falls below 0.8 (0.79) after reaching it
    late3 = np.mean([np.std(c[-3:]) for c in PSS])
    late2 = np.mean([np.std(c[-2:]) for c in PSS])
    assert claim[5] == f"{late3:.3f} ({late2:.3f})"
    # every run: its own final window and regressions (PSS s2 falls to 0.7 once after 0.85)
    r = _row(md, "pss-top-k8-s2")
    assert float(r[8]) == pytest.approx(pss_final[2], abs=5e-4) and r[11] == "1"
    assert r[10] == f"{np.std(PSS[2][-3:]):.3f}"  # late std: the final 20 % of 11 = 3 evaluations
    assert r[13] == "0.500" and r[14] == "—"  # that run's own base; not resumed, not reused
    # the claims, each with its scale and a verdict computed from the data
    claims = json.loads((out / "claims.json").read_text())
    main = next(c for c in claims if c["claim"].startswith("PSS ≥ full latent"))
    assert "seeds 0–2 (n=3)" in main["scale"] and "100-episode evaluations" in main["scale"]
    assert main["verdict"] == row[6]
    # both sides have seeds 0-2: no unpaired note, and the never-run s3 is not named; full
    # seed 2 is partial, so its side is starred as in Table II
    pi, fi = mean_interval(pss_final, 500, 0), mean_interval(full_final, 500, 0)
    assert main["result"] == f"PSS {pi.text()} vs full {fi.text()}*"
    stable = next(c for c in claims if "stable-80" in c["claim"])
    assert (
        stable["result"].startswith("earlier on 3, later on 0")
        and stable["verdict"] == "not distinguishable"
    )
    assert "sign test p = 0.25" in stable["test"]  # 3 of 3 seeds: 2 x 0.5^3
    # each condition against the base it steers, paired by seed (bases 0.40, 0.45, 0.50)
    from pss.experiments.report.stats import paired_test

    bases = {s: 0.4 + 0.05 * s for s in range(3)}
    for lab, finals in (("PSS", pss_final), ("full latent", full_final)):
        c = next(c for c in claims if c["claim"].startswith(f"{lab} > the frozen base"))
        t = paired_test(dict(enumerate(finals)), bases, (lab, "frozen base"))
        assert c["p"] == pytest.approx(t.p_paired) and c["n"] == 3
        assert c["effect"] == pytest.approx(np.mean(finals) - 0.45)
        assert c["result"] == (
            f"{lab} {np.mean(finals):.3f} vs base 0.450 over seeds 0–2 (n=3), "
            "base on the first evaluation's starts"
        )
        assert c["family"] == "fetch-main" and c["p_sign_flip"] is not None
    # the family's Holm adjustment: every paired-t row of the sweep, none of the sign test's
    tested = [c for c in claims if c["p"] is not None]
    assert {c["family"] for c in tested} == {"fetch-main"} and stable["p"] is None
    from pss.experiments.report.stats import holm

    assert [c["p_holm"] for c in tested] == pytest.approx(holm([c["p"] for c in tested]))
    # header, one row a claim, then a blank line and the line naming the Holm families
    assert (out / "claims.md").read_text().count("\n") == 2 + len(claims) + 2
    # missing and partial runs are marked
    assert "| pss-top-k8-s3 | missing (sweep fetch-main) | 0 |" in md
    assert re.search(r"\| full-s2 \| partial \(partial\) \| 11 of 11 \|", md)
    # provenance: runs, seeds, checkpoint hash and the command
    assert (
        "seeds [0, 1, 2]; checkpoint abc123; command `pss sweep fetch-main --seeds 0 1 2 3 --out"
        in md
    )
    agg = json.loads((out / "aggregates.json").read_text())
    poi = next(v for k, v in agg.items() if k.startswith("poi diffusion fetch-pick-place"))
    assert poi[0] == pytest.approx(
        np.mean([[float(a > b) + 0.5 * float(a == b) for b in full_final] for a in pss_final]),
        abs=1e-6,
    )
    # 3 and 3 seeds (the partial full-s2 has all its evaluations): no bootstrap interval
    assert poi[1:] == [None, None]


def test_html_is_self_contained(campaign, tmp_path):
    out = build_report(ReportArgs((campaign,), out=tmp_path / "rep", reps=200))
    html = (out / "report.html").read_text()
    srcs = re.findall(r'src="([^"]+)"', html)
    assert srcs and all(s.startswith("data:image/png;base64,") for s in srcs)
    assert len(srcs) == len(re.findall(r"!\[", (out / "report.md").read_text()))
    assert "<table>" in html
    for external in ("http://", "https://", "<link", "<script"):
        assert external not in html, external


def test_basis_and_k_ablations_beside_the_papers_numbers(tmp_path):
    root = tmp_path / "c"
    for seed in range(2):
        for basis, level in (("top", 0.9), ("random", 0.5), ("least", 0.6)):
            write_run(
                root / "fetch-basis" / f"pss-{basis}-k8-s{seed}",
                seed,
                "pss",
                [level] * 11,
                basis=basis,
            )
        for k, level in ((2, 0.6), (4, 0.7), (16, 0.3)):
            write_run(root / "fetch-k" / f"pss-top-k{k}-s{seed}", seed, "pss", [level] * 11, k=k)
    out = build_report(ReportArgs((root,), out=tmp_path / "rep", reps=200))
    md = (out / "report.md").read_text()
    assert _row(md, "top")[1].startswith("0.900") and "(t 95% CI, n=2)" in _row(md, "top")[1]
    assert _row(md, "random")[1].startswith("0.500") and _row(md, "least")[1].startswith("0.600")
    assert _row(md, "16")[1].startswith("0.300")
    assert _row(md, "8")[1].startswith("0.900")  # k = 8 top comes from the basis sweep's runs
    # the paper's Table III sits in its own table, with its D, not on the same axes
    assert (
        "| paper | 0.838 | 0.346 | 0.498 |" in md
        and "| paper | 0.519 | 0.714 | 0.838 | 0.129 | 0.445 |" in md
    )
    assert "Diffusion-Square, D = 28" in md
    claims = {c["claim"]: c for c in json.loads((out / "claims.json").read_text())}
    # every group ran seeds 0-1: the scale names them once
    assert "seeds 0, 1 (n=2)" in claims["basis: top > random at k = 8"]["scale"]
    assert "top:" not in claims["basis: top > random at k = 8"]["scale"]
    # identical seeds give a zero-spread difference: the t test is undefined and the exact
    # sign-flip p stands in, 2 / 2^2 = 0.5 at two seeds, so two seeds cannot confirm it
    assert claims["basis: top > random at k = 8"]["verdict"] == "not distinguishable"
    assert claims["basis: least > random at k = 8"]["verdict"] == "not distinguishable"
    assert (
        claims["the k sweep peaks at k = 8 (above both neighbours)"]["verdict"]
        == "not distinguishable"
    )


def test_a_claims_scale_names_each_groups_seeds_when_they_differ(tmp_path):
    # k = 8 (from the basis sweep) ran seeds 0-3, its neighbours 0-1, random 0-1
    root = tmp_path / "c"
    for seed in range(4):  # top differs by seed: its mean over seeds 0-1 is not over 0-3
        write_run(
            root / "fetch-basis" / f"pss-top-k8-s{seed}", seed, "pss", [0.9 + 0.01 * seed] * 11
        )
    for seed in range(2):
        write_run(
            root / "fetch-basis" / f"pss-random-k8-s{seed}", seed, "pss", [0.5] * 11, basis="random"
        )
        for k in (4, 16):
            write_run(root / "fetch-k" / f"pss-top-k{k}-s{seed}", seed, "pss", [0.6] * 11, k=k)
    out = build_report(ReportArgs((root,), out=tmp_path / "rep", reps=200))
    claims = {c["claim"]: c for c in json.loads((out / "claims.json").read_text())}
    basis = claims["basis: top > random at k = 8"]["scale"]
    assert "top: seeds 0–3 (n=4); random: seeds 0, 1 (n=2)" in basis
    k = claims["the k sweep peaks at k = 8 (above both neighbours)"]["scale"]
    assert "k=4: seeds 0, 1 (n=2); k=8: seeds 0–3 (n=4); k=16: seeds 0, 1 (n=2)" in k
    # ... while the means beside each test are over the seeds that test pairs (0 and 1): top
    # 0.905, not 0.915 over its four seeds; the seeds only k = 8 ran are named apart
    top2, one = mean_interval([0.9, 0.91], 200, 0), "(t 95% CI, n=2)"
    assert top2.text().startswith("0.905 [")
    apart = "over the paired seeds (not paired: {} seed 2 at 0.920, {} seed 3 at 0.930)"
    assert claims["basis: top > random at k = 8"]["result"] == (
        f"top {top2.text()} vs random 0.500 [0.500, 0.500] {one}, " + apart.format("top", "top")
    )
    assert claims["the k sweep peaks at k = 8 (above both neighbours)"]["result"] == "; ".join(
        f"k=8 {top2.text()} vs k={k} 0.600 [0.600, 0.600] {one}, " + apart.format("k=8", "k=8")
        for k in (4, 16)
    )


def test_one_seed_per_mode_gets_no_interval_and_no_verdict(tmp_path):
    # a bootstrap over one seed per side returns that seed every time: a point, not an interval
    # (and below 10 seeds a side the report gives no bootstrap interval at all)
    sw = tmp_path / "c" / "can-cpu"
    write_run(sw / "full-s0", 0, "full", FULL[0])
    write_run(sw / "pss-s0", 0, "pss", PSS[0])
    runs = [{"id": "full-s0", "label": "full latent"}, {"id": "pss-s0", "label": "PSS"}]
    write_json(sw / "sweep.json", {"sweep": "can-cpu", "kind": "main", "seeds": [0], "runs": runs})
    out = build_report(ReportArgs((tmp_path / "c",), out=tmp_path / "rep", reps=200))
    md = (out / "report.md").read_text()
    line = next(x for x in md.splitlines() if x.startswith("P(PSS > full latent)"))
    # PSS[0] beats FULL[0] in the final window: the point estimate stays, the interval goes
    assert line == (
        "P(PSS > full latent) over seeds, final-window means: 1.00 "
        "(n = 1 and 1; no interval below 10 seeds a side, where a bootstrap only resamples "
        "the seeds' spread: the paired test in Table II decides)."
    )
    agg = json.loads((out / "aggregates.json").read_text())
    poi = next(v for k, v in agg.items() if k.startswith("poi diffusion fetch-pick-place"))
    assert poi == [1.0, None, None]
    claims = {c["claim"]: c for c in json.loads((out / "claims.json").read_text())}
    main_claim = claims["PSS ≥ full latent (final-window mean)"]
    assert main_claim["verdict"] == "too few seeds"
    assert "seed 0 (n=1)" in main_claim["scale"]


@pytest.mark.parametrize("n_pss,n_full", [(10, 10), (10, 9), (9, 10)])
def test_the_probability_of_improvement_has_a_bootstrap_interval_only_from_ten_seeds_a_side(
    tmp_path, n_pss, n_full
):
    sw = tmp_path / "c" / "fetch-main"
    runs = []
    for seed in range(10):
        # PSS ahead on 7 of 10 seeds, behind on 3 (offsets chosen so that no two finals tie)
        gap = 0.055 if seed < 7 else -0.045
        if seed < n_full:
            write_run(sw / f"full-s{seed}", seed, "full", [0.7 + 0.01 * seed] * 11)
            runs.append({"id": f"full-s{seed}", "label": "full latent"})
        if seed < n_pss:
            write_run(sw / f"pss-s{seed}", seed, "pss", [0.7 + 0.01 * seed + gap] * 11)
            runs.append({"id": f"pss-s{seed}", "label": "PSS"})
    write_json(
        sw / "sweep.json",
        {"sweep": "fetch-main", "kind": "main", "seeds": list(range(10)), "runs": runs},
    )
    out = build_report(ReportArgs((tmp_path / "c",), out=tmp_path / "rep", reps=200))
    agg = json.loads((out / "aggregates.json").read_text())
    p, lo, hi = next(v for k, v in agg.items() if k.startswith("poi diffusion fetch-pick-place"))
    line = next(
        x for x in (out / "report.md").read_text().splitlines() if x.startswith("P(PSS > full")
    )
    assert 0 < p < 1
    if min(n_pss, n_full) == 10:
        assert 0 < lo < p < hi < 1
        assert line == (
            f"P(PSS > full latent) over seeds, final-window means: {p:.2f} [{lo:.2f}, {hi:.2f}] "
            "(rliable, stratified bootstrap, n = 10 and 10)."
        )
    else:
        assert lo is None and hi is None
        assert f"(n = {n_pss} and {n_full}; no interval below 10 seeds a side" in line
        assert "[" not in line


def test_a_single_run_gets_its_metrics_and_curve(tmp_path, capsys):
    write_run(tmp_path / "one", 0, "pss", PSS[0])
    assert (
        main(["report", str(tmp_path / "one"), "--out", str(tmp_path / "rep"), "--reps", "100"])
        == 0
    )
    md = (tmp_path / "rep" / "report.md").read_text()
    r = _row(md, "one")
    assert float(r[8]) == pytest.approx(np.mean(PSS[0][-5:]), abs=5e-4) and r[9] == "12,000"
    assert (tmp_path / "rep" / "curve.png").stat().st_size > 0


def test_a_folder_without_runs_gives_one_line(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main(["report", str(tmp_path / "empty"), "--out", str(tmp_path / "rep")]) == 2
    err = capsys.readouterr().err
    assert (
        err.count("\n") == 1
        and "no training runs under" in err
        and "config.json and evals.csv" in err
    )
    assert main(["report", str(tmp_path / "nope"), "--out", str(tmp_path / "rep")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_a_reused_copy_does_not_count_as_another_seed(campaign, tmp_path):
    import shutil

    src = campaign / "fetch-main" / "pss-top-k8-s0"
    shutil.copytree(src, campaign / "fetch-basis" / "pss-top-k8-s0")
    write_json(
        campaign / "fetch-basis" / "status.json",
        {"pss-top-k8-s0": {"state": "done", "reused_from": str(src)}},
    )
    out = build_report(ReportArgs((campaign,), out=tmp_path / "rep", reps=200))
    md = (out / "report.md").read_text()
    assert "seeds 0–2 (n=3)" in json.loads((out / "claims.json").read_text())[0]["scale"]
    assert md.count("| pss-top-k8-s0 |") == 1
    assert "from 6 trained run(s)" in md


def test_provenance_names_the_code_revision_of_each_seed(campaign, tmp_path):
    # seeds 0-1 trained on one revision, seed 2 on another, one run without a record
    for rd in (campaign / "fetch-main").iterdir():
        if not (rd / "config.json").exists():
            continue
        rec = json.loads((rd / "config.json").read_text())
        seed = rec["train"]["seed"]
        if rd.name != "full-s0":
            rec["git_revision"] = "aaaa111" if seed < 2 else "bbbb222"
        write_json(rd / "config.json", rec)
    md = build_report(ReportArgs((campaign,), out=tmp_path / "rep", reps=200)) / "report.md"
    text = md.read_text()
    assert "code revision aaaa111 (seeds 0, 1 (n=2)); bbbb222 (seed 2 (n=1))" in text
    assert "unrecorded (seed 0 (n=1))" in text


def test_a_late_window_of_one_evaluation_is_named_and_not_tested(tmp_path):
    # Can at CPU scale: 9 evaluations, so 20 % is 2 rounded up and 1 rounded down, and no seed
    # reaches 0.8. The one-evaluation window has no spread (not a spread of 0), and "tied" on
    # stable-80 means neither got there
    sw = tmp_path / "c" / "can-cpu"
    pss = [
        [0.1, 0.5, 0.7, 0.6, 0.5, 0.4, 0.3, 0.1, 0.2],
        [0.2, 0.3, 0.5, 0.6, 0.5, 0.5, 0.4, 0.3, 0.4],
    ]
    full = [
        [0.3, 0.4, 0.6, 0.5, 0.6, 0.3, 0.2, 0.3, 0.1],
        [0.2, 0.4, 0.5, 0.5, 0.6, 0.3, 0.2, 0.2, 0.1],
    ]
    runs = []
    for seed in range(2):
        write_run(sw / f"full-s{seed}", seed, "full", full[seed], total=24_000)
        write_run(sw / f"pss-s{seed}", seed, "pss", pss[seed], total=24_000)
        runs += [
            {"id": f"full-s{seed}", "label": "full latent"},
            {"id": f"pss-s{seed}", "label": "PSS"},
        ]
    write_json(
        sw / "sweep.json", {"sweep": "can-cpu", "kind": "main", "seeds": [0, 1], "runs": runs}
    )
    out = build_report(ReportArgs((tmp_path / "c",), out=tmp_path / "rep", reps=200))
    md = (out / "report.md").read_text()
    claims = {c["claim"]: c for c in json.loads((out / "claims.json").read_text())}
    late = claims["PSS varies less late in training (late std)"]
    p2 = np.mean([np.std(c[-2:]) for c in pss])
    f2 = np.mean([np.std(c[-2:]) for c in full])
    assert late["result"].startswith(
        f"late std, last 2 of 9 evaluations: PSS {p2:.3f}, full {f2:.3f}; "
        "last 1: one evaluation, no spread, not tested; binomial noise"
    )
    assert late["test"].startswith("last 2: full latent − PSS") and "last 1" not in late["test"]
    d = np.array([np.std(f[-2:]) - np.std(p[-2:]) for f, p in zip(full, pss, strict=True)])
    assert late["test"].startswith(f"last 2: full latent − PSS = {d.mean():+.3f}")
    assert late["verdict"] in ("confirmed", "contradicted", "not distinguishable")
    assert "(last" not in late["verdict"]
    # the per-condition table and each run's row show the one-evaluation window as "—"
    row = _row(
        md, "diffusion", "fetch-pick-place", "24,000 env steps, 100-episode evaluations", "PSS k=8"
    )
    assert row[5] == f"{p2:.3f} (—)"
    assert _row(md, "pss-s0")[10] == f"{np.std(pss[0][-2:]):.3f}"
    stable = claims["PSS reaches stable-80 earlier"]
    assert stable["result"] == (
        "earlier on 0, later on 0, the same step on 0, reached by neither on 2 of 2 seeds"
    )
    assert "nan" not in md


def _pair_sweep(tmp_path, pss, full, total=30_000, partial=()):
    sw = tmp_path / "c" / "fetch-main"
    runs = []
    for seed in range(len(pss)):
        for mode, curves in (("full", full), ("pss", pss)):
            rid = f"{mode}-s{seed}"
            write_run(sw / rid, seed, mode, curves[seed], total=total, done=rid not in partial)
            runs.append({"id": rid, "label": "PSS" if mode == "pss" else "full latent"})
    seeds = list(range(len(pss)))
    write_json(
        sw / "sweep.json", {"sweep": "fetch-main", "kind": "main", "seeds": seeds, "runs": runs}
    )
    out = build_report(ReportArgs((tmp_path / "c",), out=tmp_path / "rep", reps=200))
    claims = {c["claim"]: c for c in json.loads((out / "claims.json").read_text())}
    return (out / "report.md").read_text(), claims


def test_two_late_windows_that_disagree_give_both_verdicts_and_stable_80_counts_each_case(
    tmp_path,
):
    from pss.experiments.report.stats import paired_test

    ramp = [0.1, 0.2, 0.9, 0.9, 0.9, 0.9, 0.9, 0.9]  # >= 0.8 from the third: stable at 12,000
    pss = [ramp + [0.9, 0.9, 0.9], [0.3] * 8 + [0.31, 0.3, 0.3], ramp + [0.9, 0.9, 0.9]]
    full = [
        ramp + [0.5, 0.9, 0.9],  # the same stable-80 step as PSS
        [0.3] * 8 + [0.4, 0.75, 0.75],  # neither side reaches 0.8
        [0.1, 0.2, 0.3, 0.4, 0.9, 0.9, 0.9, 0.9, 0.9, 0.5, 0.9],  # later: 18,000
    ]
    md, claims = _pair_sweep(tmp_path, pss, full)
    late = claims["PSS varies less late in training (late std)"]
    v = {}
    for k in (3, 2):
        lf = {s: float(np.std(c[-k:])) for s, c in enumerate(full)}
        lp = {s: float(np.std(c[-k:])) for s, c in enumerate(pss)}
        v[k] = paired_test(lf, lp, ("full latent", "PSS")).verdict
        assert f"last {k} of 11 evaluations: PSS {np.mean(list(lp.values())):.3f}" in late["result"]
        assert (
            f"last {k}: full latent − PSS = {np.mean([lf[s] - lp[s] for s in lf]):+.3f}"
            in (late["test"])
        )
    assert v[3] != v[2]  # the data were chosen so: the 3-window is consistent, the 2-window not
    assert late["verdict"] == f"{v[3]} (last 2: {v[2]})"
    assert "last 1" not in late["result"]
    stable = claims["PSS reaches stable-80 earlier"]
    assert stable["result"] == (
        "earlier on 1, later on 0, the same step on 1, reached by neither on 1 of 3 seeds"
    )
    assert "regressions = evaluations below 0.8 after the first one at or above it" in md


def test_runs_too_short_for_a_late_window_of_two_are_not_tested_and_show_no_number(tmp_path):
    # 5 evaluations: 20 % is one evaluation either way; a partial run of 4 drops out alike
    pss = [[0.1, 0.3, 0.5, 0.6, 0.7], [0.2, 0.3, 0.4, 0.6, 0.6]]
    full = [[0.1, 0.2, 0.4, 0.5, 0.6], [0.2, 0.2, 0.3, 0.5, 0.4]]
    md, claims = _pair_sweep(tmp_path, pss, full, total=12_000)
    late = claims["PSS varies less late in training (late std)"]
    assert late["verdict"] == "too few evaluations (5) for a late window of 2"
    assert late["test"] == "—"
    assert late["result"].startswith("late std, last 1: one evaluation, no spread, not tested;")
    assert _row(md, "pss-s0")[10] == "—" and _row(md, "full-s1")[10] == "—"
    row = _row(
        md, "diffusion", "fetch-pick-place", "12,000 env steps, 100-episode evaluations", "PSS k=8"
    )
    assert row[5] == "— (—)"
    assert "nan" not in md and "nan" not in json.dumps(late)


def test_a_partial_run_without_a_late_window_drops_out_of_the_late_std_test(tmp_path):
    ramp = [0.1, 0.3, 0.5, 0.6, 0.5, 0.4, 0.3, 0.4]
    pss = [ramp + [0.5, 0.4, 0.3], ramp + [0.6, 0.3, 0.3], [0.1, 0.3, 0.5, 0.6]]
    full = [ramp + [0.2, 0.6, 0.3], ramp + [0.1, 0.5, 0.2], ramp + [0.3, 0.6, 0.1]]
    md, claims = _pair_sweep(tmp_path, pss, full, partial=("pss-s2",))
    late = claims["PSS varies less late in training (late std)"]
    # pss-s2 has 4 evaluations (its own 20 %: one): seeds 0 and 1 are tested, and only they
    # are averaged
    lp3 = np.mean([np.std(c[-3:]) for c in pss[:2]])
    lf3 = np.mean([np.std(c[-3:]) for c in full[:2]])
    assert (
        f"last 3 of 11 evaluations, shorter runs over their own last 20 %: PSS {lp3:.3f}, "
        f"full {lf3:.3f}" in late["result"]
    )
    assert "(paired t 95% CI, n=2" in late["test"]
    assert "nan" not in json.dumps(late)


def test_the_final_window_claim_pairs_its_means_and_names_a_seed_only_one_side_has(tmp_path):
    sw = tmp_path / "c" / "fetch-main"
    runs = []
    for seed in range(3):
        write_run(sw / f"full-s{seed}", seed, "full", FULL[seed])
        runs.append({"id": f"full-s{seed}", "label": "full latent"})
        if seed < 2:  # the third PSS seed has not run yet
            write_run(sw / f"pss-s{seed}", seed, "pss", PSS[seed])
        runs.append({"id": f"pss-s{seed}", "label": "PSS"})
    write_json(
        sw / "sweep.json", {"sweep": "fetch-main", "kind": "main", "seeds": [0, 1, 2], "runs": runs}
    )
    out = build_report(ReportArgs((tmp_path / "c",), out=tmp_path / "rep", reps=200))
    claims = {c["claim"]: c for c in json.loads((out / "claims.json").read_text())}
    main_claim = claims["PSS ≥ full latent (final-window mean)"]
    pf = [float(np.mean(c[-5:])) for c in PSS[:2]]
    ff = [float(np.mean(c[-5:])) for c in FULL]
    # the two means are over seeds 0 and 1, the test's pairs: their difference is its estimate
    ip, iff = mean_interval(pf, 200, 0), mean_interval(ff[:2], 200, 0)
    assert main_claim["result"] == (
        f"PSS {ip.text()} vs full {iff.text()}, over the paired seeds "
        f"(not paired: full seed 2 at {ff[2]:.3f})"
    )
    # the same, pinned as text (t intervals over two seeds: mean ± 12.706 · sd / √2)
    assert main_claim["result"] == (
        "PSS 0.917 [0.879, 0.955] (t 95% CI, n=2) vs full 0.840 [0.789, 0.891] (t 95% CI, n=2), "
        "over the paired seeds (not paired: full seed 2 at 0.784)"
    )
    d = np.mean(pf) - np.mean(ff[:2])
    assert main_claim["test"].startswith(f"PSS − full latent = {d:+.3f}")
    assert "paired t 95% CI, n=2" in main_claim["test"]
    # Table II keeps every seed of each side
    md = (out / "report.md").read_text()
    row = _row(md, "diffusion", "fetch-pick-place")
    assert row[3].startswith(f"{np.mean(ff):.3f}") and "n=3" in row[3]
    assert row[4].startswith(f"{np.mean(pf):.3f}") and "n=2" in row[4]


def test_a_claim_names_a_run_without_a_final_window_and_a_seed_without_a_base(tmp_path):
    sw = tmp_path / "c" / "fetch-main"
    runs = []
    for seed in range(3):
        # PSS seed 2 has three evaluations so far, too few for the window of 5; full seed 1 has
        # no frozen-base evaluation
        rates = PSS[seed][:3] if seed == 2 else PSS[seed]
        write_run(sw / f"pss-s{seed}", seed, "pss", rates, done=seed != 2)
        write_run(sw / f"full-s{seed}", seed, "full", FULL[seed], base=None if seed == 1 else 0.45)
        runs += [
            {"id": f"pss-s{seed}", "label": "PSS"},
            {"id": f"full-s{seed}", "label": "full latent"},
        ]
    write_json(
        sw / "sweep.json", {"sweep": "fetch-main", "kind": "main", "seeds": [0, 1, 2], "runs": runs}
    )
    out = build_report(ReportArgs((tmp_path / "c",), out=tmp_path / "rep", reps=200))
    claims = {c["claim"]: c for c in json.loads((out / "claims.json").read_text())}
    main_claim = claims["PSS ≥ full latent (final-window mean)"]
    ff2 = float(np.mean(FULL[2][-5:]))
    assert main_claim["result"].endswith(
        f"over the paired seeds (not paired: full seed 2 at {ff2:.3f}, "
        "PSS seed 2 without a final window)"
    )
    assert main_claim["n"] == 2
    based = claims["full latent > the frozen base (final-window mean − base)"]
    assert based["n"] == 2 and based["result"].endswith(
        "over seeds 0, 2 (n=2), base on the first evaluation's starts "
        "(no base measured: seed 1 (n=1))"
    )


def _base_by_eval(folder, seed, rows):
    """``base_by_eval-s<seed>.csv`` as scripts/base_by_evaluation.py writes it."""
    with open(folder / f"base_by_eval-s{seed}.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["index", "env_steps", "success_rate", "n_episodes", "mean_length"])
        for index, step, rate, n in rows:
            w.writerow([index, step, f"{rate:.6f}", n, "30.00"])


def test_the_base_on_the_final_windows_own_starts_replaces_the_first_evaluations(tmp_path):
    sw = tmp_path / "c" / "fetch-main"
    runs = []
    seeds = range(6)
    for seed in seeds:
        for mode, curves in (("full", FULL), ("pss", PSS)):
            write_run(sw / f"{mode}-s{seed}", seed, mode, curves[seed % 3], base=0.45)
            runs.append(
                {"id": f"{mode}-s{seed}", "label": "PSS" if mode == "pss" else "full latent"}
            )
    # seed 5's file would also be read by a run of another task in the folder: not used
    write_run(sw / "other-s5", 5, "pss", PSS[0], base=0.45, task="robomimic-can")
    write_json(
        sw / "sweep.json",
        {"sweep": "fetch-main", "kind": "main", "seeds": list(seeds), "runs": runs},
    )
    last5 = [(i, 3000 * i) for i in range(6, 11)]  # the window: evaluations 6-10, 18k-30k
    # seed 0: 60/100 at each of the five -> 0.6; seed 1: pooled 350/500 = 0.7
    _base_by_eval(sw, 0, [(i, st, 0.6, 100) for i, st in last5])
    _base_by_eval(
        sw,
        1,
        [(i, st, r, 100) for (i, st), r in zip(last5, (0.5, 0.6, 0.7, 0.8, 0.9), strict=True)],
    )
    # seed 2 measured one evaluation short of the window, seed 3 on other episode counts, seed
    # 4 at the same indices but other env steps, seed 5 shared with another task: all four
    # keep the first evaluation's base
    _base_by_eval(sw, 2, [(i, st, 0.9, 100) for i, st in last5[1:]])
    _base_by_eval(sw, 3, [(i, st, 0.9, 20) for i, st in last5])
    _base_by_eval(sw, 4, [(i, st + 1000, 0.9, 100) for i, st in last5])
    _base_by_eval(sw, 5, [(i, st, 0.9, 100) for i, st in last5])
    out = build_report(ReportArgs((tmp_path / "c",), out=tmp_path / "rep", reps=200))
    claims = {c["claim"]: c for c in json.loads((out / "claims.json").read_text())}
    c = claims["PSS > the frozen base (final-window mean − base)"]
    pf = [float(np.mean(PSS[s % 3][-5:])) for s in seeds]
    bases = [0.6, 0.7, 0.45, 0.45, 0.45, 0.45]
    assert c["effect"] == pytest.approx(np.mean(pf) - np.mean(bases))
    assert c["result"] == (
        f"PSS {np.mean(pf):.3f} vs base {np.mean(bases):.3f} over seeds 0–5 (n=6), base on the "
        "final window's starts for seeds 0, 1 (n=2); on the first evaluation's starts for "
        "seeds 2–5 (n=4)"
    )
    md = (out / "report.md").read_text()
    assert _row(md, "pss-s1")[13] == "0.450; final window 0.700"
    assert _row(md, "pss-s2")[13] == "0.450" and _row(md, "pss-s5")[13] == "0.450"
    # Table II's base column stays the first evaluation's, as its header says
    assert (
        _lead(
            _row(md, "diffusion", "fetch-pick-place", "30,000 env steps, 100-episode evaluations")[
                8
            ]
        )
        == 0.45
    )


def test_a_pair_without_a_common_seed_says_so(tmp_path):
    sw = tmp_path / "c" / "fetch-basis"
    write_run(sw / "pss-top-k8-s0", 0, "pss", [0.9] * 11)
    write_run(sw / "pss-random-k8-s1", 1, "pss", [0.5] * 11, basis="random")
    out = build_report(ReportArgs((tmp_path / "c",), out=tmp_path / "rep", reps=200))
    claims = {c["claim"]: c for c in json.loads((out / "claims.json").read_text())}
    assert claims["basis: top > random at k = 8"]["result"] == (
        "top vs random: no seed with a final window on both sides "
        "(top seed 0 at 0.900, random seed 1 at 0.500)"
    )
    assert claims["basis: top > random at k = 8"]["verdict"] == "too few seeds"


def test_two_runs_of_one_condition_and_seed_that_learn_differently_are_not_copies(tmp_path):
    """An ablation's runs share condition, seed and checkpoint but differ in a learning field:
    both count. A reused copy (the same record in another folder) still counts once."""
    import shutil

    from pss.experiments.report.runs import load_runs

    a = tmp_path / "s1" / "baseline-s0"
    b = tmp_path / "s1" / "utd20-s0"
    write_run(a, 0, "pss", [0.5] * 11)
    write_run(b, 0, "pss", [0.6] * 11)
    cfg = json.loads((b / "config.json").read_text())
    cfg["train"]["updates_per_vector_step"] = 20.0
    (b / "config.json").write_text(json.dumps(cfg))
    shutil.copytree(a, tmp_path / "s2" / "baseline-s0")  # a copy of the first in another sweep
    runs, _ = load_runs((tmp_path,))
    assert sorted(r.path.name for r in runs) == ["baseline-s0", "utd20-s0"]


def test_the_report_shows_its_stages_and_no_progress_silences_them(campaign, tmp_path, capsys):
    build_report(ReportArgs((campaign,), out=tmp_path / "a", reps=200))
    err = capsys.readouterr().err
    assert "report (" in err and "stage" in err  # a bar over the stages on stderr
    build_report(ReportArgs((campaign,), out=tmp_path / "b", reps=200, progress=False))
    assert "report (" not in capsys.readouterr().err
    assert (tmp_path / "a" / "claims.md").read_text() == (tmp_path / "b" / "claims.md").read_text()


def test_a_sweep_that_states_its_window_is_reported_over_it(tmp_path):
    """can-flow-confirm's runs are read over their sweep's own final window (the last 3 of 7
    evaluations), every other sweep's over the report's --window (the last 5)."""
    rates = [1.0, 0.0, 0.0, 0.0, 0.6, 0.9, 0.9]  # last 3: 0.800; last 5: 0.480
    for name, seed in (("can-flow-confirm", 10), ("can-cpu", 11)):  # two runs, not one copied
        sw = tmp_path / "c" / name
        write_run(sw / f"pss-s{seed}", seed, "pss", rates, total=18_000)
        runs = [{"id": f"pss-s{seed}", "label": "PSS"}]
        write_json(
            sw / "sweep.json", {"sweep": name, "kind": "main", "seeds": [seed], "runs": runs}
        )
    from pss.experiments.report.build import _Builder
    from pss.experiments.report.runs import load_runs

    runs, missing = load_runs([tmp_path / "c"])
    b = _Builder(
        ReportArgs((tmp_path / "c",), out=tmp_path / "rep", reps=100), runs, missing, tmp_path
    )
    finals = {r.sweep: b.m[r.path].final for r in runs}
    assert finals["can-flow-confirm"] == pytest.approx(0.8)
    assert finals["can-cpu"] == pytest.approx(0.48)


def test_adaptive_bases_are_compared_with_the_global_one_by_seed_and_kept_out_of_table_ii(
    tmp_path,
):
    from pss.experiments.report.stats import holm

    sw = tmp_path / "c" / "fetch-adaptive"
    rng = np.random.default_rng(0)
    runs = []
    level = lambda seed: 0.7 + 0.04 * seed  # noqa: E731  (seeds differ; pairing removes that)
    base = lambda seed: 0.4 + 0.03 * seed  # noqa: E731
    # global and cluster ran seeds 0-4, local seeds 1-5: pairs on the common seeds 1-4 only
    for adapt, shift, seeds in (("global", 0.0, range(5)), ("cluster", 0.0, range(5)),
                                ("local", 0.08, range(1, 6))):  # fmt: skip
        for seed in seeds:
            noise = rng.normal(0, 0.01, 11)
            rates = np.clip(level(seed) + shift + noise, 0, 1).round(3).tolist()
            rid = f"pss-{adapt}-s{seed}"
            write_run(sw / rid, seed, "pss", rates, adapt=adapt, base=base(seed))
            runs.append({"id": rid, "label": adapt})
    write_json(
        sw / "sweep.json",
        {"sweep": "fetch-adaptive", "kind": "adaptive", "seeds": list(range(6)), "runs": runs},
    )
    out = build_report(ReportArgs((tmp_path / "c",), out=tmp_path / "rep", reps=200))
    md = (out / "report.md").read_text()
    assert "## State-adaptive bases at k = 8: diffusion H = ? on fetch-pick-place" in md
    assert "Table II" not in md  # the global arm is not a PSS row of the main comparison
    assert [r[0] for r in (_row(md, "global"), _row(md, "cluster"), _row(md, "local"))] == [
        "global", "cluster", "local",
    ]  # fmt: skip
    assert _row(md, "global")[3] == "—"
    assert _row(md, "local")[3].startswith("local − global = +0.08")
    claims = {c["claim"]: c for c in json.loads((out / "claims.json").read_text())}
    local = claims["a state-adaptive basis (local) > the global basis at k = 8"]
    cluster = claims["a state-adaptive basis (cluster) > the global basis at k = 8"]
    # paired by seed on 1-4 (by position, seed 1 against 0, ... the effect would be +0.12)
    assert local["verdict"] == "confirmed" and local["n"] == 4
    assert local["effect"] == pytest.approx(0.08, abs=0.01)
    assert cluster["verdict"] == "not distinguishable" and cluster["n"] == 5
    # the two means beside the test are over its pairs (seeds 1-4), so their difference is its
    # effect; seed 0 (global only) and seed 5 (local only) are named apart
    mean_of = lambda text, lab: float(text.split(f"{lab} ")[1].split()[0])  # noqa: E731
    assert mean_of(local["result"], "local") - mean_of(local["result"], "global") == (
        pytest.approx(local["effect"], abs=0.0015)
    )
    assert local["result"].startswith("local ") and " vs global " in local["result"]
    assert "(t 95% CI, n=4)" in local["result"] and "n=5" not in local["result"]
    assert local["result"].endswith(
        f"over the paired seeds (not paired: local seed 5 at {_final_of(sw / 'pss-local-s5'):.3f}, "
        f"global seed 0 at {_final_of(sw / 'pss-global-s0'):.3f})"
    )
    # every arm against the base of its own seeds (the base differs by seed)
    based = claims["PSS with the local basis > the frozen base (final-window mean − base)"]
    want = np.mean([level(s) + 0.08 - base(s) for s in range(1, 6)])
    assert based["effect"] == pytest.approx(want, abs=0.01) and based["n"] == 5
    # one Holm family: the sweep's five claims (two against global, three against the base)
    assert {c["family"] for c in claims.values()} == {"fetch-adaptive"} and len(claims) == 5
    ps = [c["p"] for c in claims.values()]
    for c, q in zip(claims.values(), holm(ps), strict=True):
        assert c["p_holm"] == pytest.approx(q)
    assert min(c["p_holm"] for c in claims.values()) == pytest.approx(min(1.0, 5 * min(ps)))
    assert list(out.glob("adaptive_fetch-pick-place_diffusion_k8_abc123_*.png"))


def _final_of(run):
    """A run's final-window mean, from its evals.csv: the report's default window, the last 5."""
    with open(run / "evals.csv") as f:
        rates = [float(row["success_rate"]) for row in csv.DictReader(f)]
    return float(np.mean(rates[-5:]))


def test_runs_outside_a_sweep_whose_basis_adapts_stay_out_of_the_basis_ablation(tmp_path):
    root = tmp_path / "c"
    for seed in range(2):
        write_run(root / f"top-s{seed}", seed, "pss", [0.9] * 11)
        write_run(root / f"random-s{seed}", seed, "pss", [0.5] * 11, basis="random")
        write_run(root / f"local-s{seed}", seed, "pss", [0.99] * 11, adapt="local")
    out = build_report(ReportArgs((root,), out=tmp_path / "rep", reps=200))
    md = (out / "report.md").read_text()
    ablation = md[md.index("## Basis ablation") : md.index("## State-adaptive")]
    assert _row(ablation, "top")[1].startswith("0.900")  # the local runs are not "top" here
    adaptive = md[md.index("## State-adaptive") :]
    assert _row(adaptive, "global")[1].startswith("0.900")  # ... they are compared with it
    assert _row(adaptive, "local")[1].startswith("0.990")


def _lead(cell):
    """The number a table cell starts with."""
    return float(cell.split()[0].rstrip("*"))


def _visual_campaign(
    root, pixel_shift, seeds=range(3), pixel_wall=12000.0, enc_seeds=None, noise=0.005
):
    """fetch-visual-flow (full latent and PSS on the base's features, ``seeds``) and the encoder
    sweep beside it (``enc_seeds``, default the same), on their own schedule (4 evaluations,
    every 10k; the sweeps' final window is the last 2): the encoder sweep's features arm reused
    (copied) from the first, its pixel arm its own runs. The base's features learn to
    0.7 + 0.05 * seed (plus ``noise``); pixels ``pixel_shift`` above."""
    rng = np.random.default_rng(1)
    enc_seeds = seeds if enc_seeds is None else enc_seeds
    sched = {"eval_every": 10_000, "visual_base": True}
    seen = {**sched, "sac_image_encoder": "base"}
    main, enc = root / "fetch-visual-flow", root / "fetch-visual-encoder"
    main_runs, enc_runs, status = [], [], {}
    for seed in seeds:
        level = 0.7 + 0.05 * seed
        write_run(main / f"full-s{seed}", seed, "full", [0.4] * 4, base=0.4, **seen)
        features = np.clip(level + rng.normal(0, noise, 4), 0, 1).round(3).tolist()
        write_run(main / f"pss-top-k8-s{seed}", seed, "pss", features, base=0.4, wall=3000.0,
                  **seen)  # fmt: skip
        main_runs += [{"id": f"full-s{seed}", "label": "full latent"},
                      {"id": f"pss-top-k8-s{seed}", "label": "PSS"}]  # fmt: skip
    for seed in enc_seeds:
        shutil.copytree(main / f"pss-top-k8-s{seed}", enc / f"pss-top-k8-s{seed}")
        status[f"pss-top-k8-s{seed}"] = {"state": "done", "reused_from": str(main)}
        level = 0.7 + 0.05 * seed
        pixels = np.clip(level + pixel_shift + rng.normal(0, noise, 4), 0, 1).round(3).tolist()
        write_run(enc / f"pss-top-k8-pixels-s{seed}", seed, "pss", pixels, base=0.4,
                  wall=pixel_wall, **sched, sac_image_encoder="sac")  # fmt: skip
        enc_runs += [{"id": f"pss-top-k8-s{seed}", "label": "base features"},
                     {"id": f"pss-top-k8-pixels-s{seed}", "label": "pixels"}]  # fmt: skip
    write_json(main / "sweep.json", {"seeds": list(seeds), "sweep": "fetch-visual-flow",
                                     "kind": "main", "runs": main_runs})  # fmt: skip
    write_json(enc / "sweep.json", {"seeds": list(enc_seeds), "sweep": "fetch-visual-encoder",
                                    "kind": "encoder", "runs": enc_runs})  # fmt: skip
    write_json(enc / "status.json", status)
    return root


_FAMILY = (
    "fetch-visual-encoder (PSS k = 8, top basis, base abc123, 30,000 env steps, 100-episode "
    "evaluations)"
)
_SECTION = "## SAC's image encoder: PSS k = 8, top basis, diffusion visual base"


def _report(root, out, **args):
    return (build_report(ReportArgs((root,), out=out, reps=200, **args)) / "report.md").read_text()


def test_pixel_sac_is_compared_with_the_base_features_by_seed_and_kept_out_of_table_ii(tmp_path):
    # the encoder sweep ran seeds 1-2 only: pairs on those two with fetch-visual-flow's features
    # runs of seeds 0-2 (by position, seed 1 against 0, ... the difference would be +0.15)
    root = _visual_campaign(tmp_path / "c", pixel_shift=0.1, enc_seeds=(1, 2))
    out = tmp_path / "rep"
    md = _report(root, out)
    before = md[: md.index(_SECTION)]
    # Table II: the visual pair on the base's features only, over the sweep's window (the last
    # 2 of 4 evaluations); the reused copies are not second seeds
    row = _row(before, "diffusion", "fetch-pick-place",
               "30,000 env steps, 100-episode evaluations, SAC on base features")  # fmt: skip
    assert _lead(row[4]) == pytest.approx(0.75, abs=0.01) and "n=3" in row[4]  # 0.7 + 0.05
    assert _lead(row[3]) == pytest.approx(0.4)
    assert "SAC on pixels" not in before  # no half row of pixel runs in Table II
    section = md[md.index(_SECTION) :]
    features, pixels = _row(section, "base features"), _row(section, "pixels")
    assert _lead(features[1]) == pytest.approx(0.75, abs=0.01) and "n=3" in features[1]
    assert _lead(pixels[1]) == pytest.approx(0.875, abs=0.01) and "n=2" in pixels[1]
    assert features[3] == "3,000 s (3)" and pixels[3] == "12,000 s (2)"
    assert re.search(r"paired by seed: pixels − base features = \+0\.(09|10)\d \[.*n=2;", section)
    # the rule applied to the data: pixels learn better by the test, so the dearer one wins
    assert "base features is the cheaper; pixels takes 4.0x its wall time" in section
    assert "the dearer pixels learns better by the paired test, so it is the default" in section
    claims = {c["claim"]: c for c in json.loads((out / "claims.json").read_text())}
    c = claims["pixel SAC (its own encoder) > SAC on the visual base's frozen features"]
    assert c["verdict"] == "confirmed" and c["n"] == 2 and c["family"] == _FAMILY
    assert c["effect"] == pytest.approx(0.1, abs=0.01)
    assert c["p_holm"] == pytest.approx(c["p"])  # its own family of one row
    # the claim's two means are over the pairs (seeds 1-2), not the table's three features seeds
    assert c["result"].startswith("pixels ") and " vs base features " in c["result"]
    assert "n=3" not in c["result"] and c["result"].count(", n=2)") == 2
    mean_of = lambda lab: float(c["result"].split(f"{lab} ")[1].split()[0])  # noqa: E731
    assert mean_of("base features") == pytest.approx(0.775, abs=0.01)  # seeds 1-2; 0.75 over 0-2
    assert mean_of("pixels") - mean_of("base features") == pytest.approx(c["effect"], abs=0.0015)
    assert "over the paired seeds (not paired: base features seed 0 at " in c["result"]
    assert list(out.glob("encoder_fetch-pick-place_diffusion_pss-k-8-top-basis_abc123_*.png"))


def test_the_cheaper_encoder_stays_the_default_when_the_dearer_does_not_learn_better(tmp_path):
    text = _report(_visual_campaign(tmp_path / "c", pixel_shift=0.0), tmp_path / "rep")
    assert "the dearer pixels does not learn better by the paired test" in text
    assert "so the cheaper base features is the default" in text
    # pixels the cheaper: the rule follows the measured cost, not the arm's name
    text = _report(
        _visual_campaign(tmp_path / "p", pixel_shift=0.0, pixel_wall=1000.0), tmp_path / "rep-p"
    )
    assert "pixels is the cheaper; base features takes 3.0x its wall time" in text
    assert "so the cheaper pixels is the default" in text
    # one seed a side: no decision
    text = _report(
        _visual_campaign(tmp_path / "d", pixel_shift=0.3, seeds=range(1)), tmp_path / "r1"
    )
    assert "too few paired seeds to test, so no decision yet" in text


def test_the_rule_reads_the_claims_verdict_and_a_tie_names_no_cheaper_arm(tmp_path):
    # every seed moved by exactly +0.1: the interval is a point above 0, but the claim's
    # verdict (the exact sign-flip p, 0.25 at n = 3) is not distinguishable, and so is the rule
    root = _visual_campaign(tmp_path / "c", pixel_shift=0.1, noise=0.0)
    text = _report(root, tmp_path / "rep")
    assert (
        "the dearer pixels does not learn better by the paired test (not distinguishable)" in text
    )
    claims = json.loads((tmp_path / "rep" / "claims.json").read_text())
    assert [c["verdict"] for c in claims if c["claim"].startswith("pixel SAC")] == [
        "not distinguishable"
    ]
    # wall times within 5 %: no cheaper arm, the shipped default stands in
    text = _report(_visual_campaign(tmp_path / "t", 0.0, pixel_wall=3100.0), tmp_path / "r2")
    assert "within 5% of each other (3,000 s and 3,100 s), so neither is the cheaper" in text
    assert "so the cheaper base features is the default" in text


@pytest.mark.parametrize(
    ("verdict", "px_wall", "bf_wall", "default"),
    [
        # the claim "pixels > base features" contradicted: base features learns better, so it
        # is the default whichever arm is cheaper
        ("contradicted", 1000.0, 3000.0, "the dearer base features learns better"),
        ("contradicted", 3000.0, 1000.0, "so the cheaper base features is the default"),
        # a tie names no cheaper arm; the dearer one stands for pixels and still wins on a
        # confirmed claim
        ("confirmed", 3100.0, 3000.0, "the dearer pixels learns better"),
        # 5 % of the smaller time exactly is a tie; a little over it is not (145 s is under 5 %
        # of the larger 3,000 s, over 5 % of the smaller 2,855 s)
        ("not distinguishable", 3150.0, 3000.0, "so the cheaper base features is the default"),
        ("not distinguishable", 2855.0, 3000.0, "so the cheaper pixels is the default"),
    ],
)
def test_the_encoder_rule_on_each_verdict_and_at_the_tie_boundary(
    verdict, px_wall, bf_wall, default
):
    from pss.experiments.report.build import _Builder

    text = _Builder._default_encoder(verdict, {"pixels": px_wall, "base features": bf_wall}, 0)
    assert default in text
    tie = abs(px_wall - bf_wall) <= 0.05 * min(px_wall, bf_wall)
    assert ("so neither is the cheaper" in text) == tie
    assert f"({verdict})" in text or "learns better by the paired test, so it is" in text


def test_the_encoder_rule_makes_no_decision_without_walls_or_while_runs_go():
    from pss.experiments.report.build import _Builder

    walls = {"pixels": 9000.0, "base features": 3000.0}
    assert _Builder._default_encoder("confirmed", walls, 2) == (
        "2 runs still going: no decision yet."
    )
    text = _Builder._default_encoder("confirmed", {**walls, "pixels": None}, 0)
    assert "needs the wall time of a finished run of each arm: no decision yet" in text
    assert "is the default" not in text


@pytest.mark.parametrize("unfinished", ["pixels-missing", "features-partial"])
def test_no_encoder_decision_while_a_run_is_going(tmp_path, unfinished):
    root = _visual_campaign(tmp_path / "c", pixel_shift=0.3)
    if unfinished == "pixels-missing":  # listed in sweep.json, never started
        shutil.rmtree(root / "fetch-visual-encoder" / "pss-top-k8-pixels-s2")
    else:  # the features arm's run (its original in fetch-visual-flow) not finished
        (root / "fetch-visual-flow" / "pss-top-k8-s1" / "done.json").unlink()
        (root / "fetch-visual-encoder" / "pss-top-k8-s1" / "done.json").unlink()
    text = _report(root, tmp_path / "rep")
    assert "1 run still going: no decision yet." in text
    assert "is the default" not in text


def test_the_encoder_section_needs_an_encoder_sweep_and_both_arms(tmp_path):
    """Without the encoder sweep (only fetch-visual-flow) there is no encoder section, and a
    loose pixel run outside any sweep is a condition of its own, not a seed of Table II's PSS."""
    root = _visual_campaign(tmp_path / "c", pixel_shift=0.0)
    shutil.rmtree(root / "fetch-visual-encoder")
    write_run(root / "loose" / "pixels-s7", 7, "pss", [0.1] * 4, eval_every=10_000,
              visual_base=True, sac_image_encoder="sac")  # fmt: skip
    text = _report(root, tmp_path / "rep", window=2)  # a loose run has no sweep's window
    assert "SAC's image encoder" not in text
    row = _row(text, "diffusion", "fetch-pick-place",
               "30,000 env steps, 100-episode evaluations, SAC on base features")  # fmt: skip
    assert _lead(row[4]) == pytest.approx(0.75, abs=0.01) and "n=3" in row[4]
    alone = _row(text, "diffusion", "fetch-pick-place",
                 "30,000 env steps, 100-episode evaluations, SAC on pixels")  # fmt: skip
    assert alone[3] == "—" and alone[4].startswith("0.100")
