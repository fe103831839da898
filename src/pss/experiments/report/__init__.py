"""``pss report DIR... --out REPORT_DIR``: the paper's tables and figures from run or sweep folders.

It reads only the small files a run folder keeps (``config.json``, ``evals.csv``,
``metrics.jsonl``, ``spectrum.json``; a sweep's ``sweep.json`` / ``status.json`` /
``done.json``), so a committed campaign regenerates its report without checkpoints or replay.

``report.md`` and a self-contained ``report.html`` (figures embedded) hold:

- the decoder-response spectra of every base found (E(k) against k, the k/D diagonal, k = 8);
- learning curves per (task, family) with full latent and PSS overlaid: a thin line per seed,
  the mean in bold and a 95 % band (bootstrap over seeds);
- the basis-ablation and dimension-sweep figures;
- Table II (final-window means), the stable-80 / late-std / regression claims and Table III, each
  beside the paper's number (docs/protocol.md);
- multi-seed aggregates (mean and IQM over seeds with stratified-bootstrap 95 % intervals and
  the probability of improvement, from rliable);
- for every number: the runs, seeds, checkpoint hash and the command that made it.

Missing runs (listed in a sweep but absent) and partial runs (fewer evaluations than their
config schedules, or no ``done.json`` in a sweep) are marked, never dropped silently.
"""

from pss.experiments.report.build import ReportArgs, build_report


def run_report_command(args: ReportArgs) -> None:
    """``pss report``: build, then name the files."""
    out = build_report(args)
    print(f"report: {out}/report.md, {out}/report.html")


__all__ = ["ReportArgs", "build_report", "run_report_command"]
