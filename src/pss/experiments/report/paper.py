"""What the paper reports (final-five means; Table III at 4e6 steps on Diffusion-Square, D = 28),
for the report to set beside its own numbers (docs/protocol.md)."""

from __future__ import annotations

PAPER_TABLE_II = {
    ("diffusion", "robomimic-lift"): (0.981, 0.981),
    ("diffusion", "robomimic-can"): (0.831, 0.884),
    ("diffusion", "robomimic-square"): (0.716, 0.878),
    ("flow", "robomimic-lift"): (0.773, 0.999),
    ("flow", "robomimic-can"): (0.302, 0.914),
    ("flow", "robomimic-square"): (0.362, 0.459),
}
PAPER_BASIS = {"top": 0.838, "random": 0.346, "least": 0.498}
PAPER_K = {2: 0.519, 4: 0.714, 8: 0.838, 16: 0.129, 28: 0.445}
PAPER_E8 = "diffusion >= 0.979 on all three tasks; flow 0.842-0.981; isotropic 8/28 = 0.286"
REPORTING_HORIZON = {("flow", "robomimic-lift"): 2_000_000}
"""Flow-Lift: the paper reports the last five evaluations at or before 2e6 steps."""
PAPER_TABLE_III_D = 28
"""Table III's ablations ran on Diffusion-Square, whose noise has D = 28."""
