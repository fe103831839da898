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
    "updates-per-transition-times-envs": (
        "src/pss/learning/config.py",
        "        return self.updates_per_vector_step\n",
        "        return self.updates_per_vector_step * self.n_envs\n",
        [
            "tests/experiments/test_runner.py::test_paper_presets_state_the_papers_numbers",
            "tests/experiments/test_runner.py::test_checkpoint_holds_the_learner_state",
            "tests/experiments/test_runner.py::test_presets_run_end_to_end",
            "tests/experiments/test_runner.py::test_estimate_only_prints_the_cost_and_suggests_the_cpu_variant",
        ],
    ),
    "lift-relative-block-in-1.5.2-sign": (
        "src/pss/envs/robomimic.py",
        'od["gripper_to_cube_pos"] = eef_pos - np.asarray(od["cube_pos"])',
        'od["gripper_to_cube_pos"] = np.asarray(od["cube_pos"]) - eef_pos',
        ["tests/envs/test_envs.py::test_lift_relative_block_is_eef_minus_cube_as_in_robosuite_141"],
    ),
    "can-square-relative-pose-stale": (
        "src/pss/envs/robomimic.py",
        "        else:\n            # The object's pose in the gripper frame",
        "        elif False:\n            # The object's pose in the gripper frame",
        [
            "tests/envs/test_envs.py::test_can_and_square_relative_pose_is_the_object_in_the_gripper_frame"
        ],
    ),
    "success-always-terminates": (
        "src/pss/envs/base.py",
        "terminated = self._success and self.end_on_success",
        "terminated = self._success",
        ["tests/envs/test_envs.py::test_without_end_on_success_the_episode_runs_to_the_time_limit"],
    ),
    "normalized-env-ignores-action-statistics": (
        "src/pss/envs/base.py",
        "a = self.normalization.unnormalize_action(np.clip(a, -1.0, 1.0))",
        "a = np.clip(a, -1.0, 1.0)",
        [
            "tests/envs/test_envs.py::test_normalized_and_raw_envs_step_identically_under_unnormalize_action"
        ],
    ),
    "euler-at-the-wrong-times": (
        "src/pss/generators/flow.py",
        "self._times = torch.arange(k, dtype=torch.float32, device=self.device) * (\n            s.flow_time_scale / k\n        )",
        "self._times = torch.linspace(0, s.flow_time_scale, k, device=self.device)",
        ["tests/generators/test_samplers.py::test_euler_steps_at_every_time"],
    ),
    "complement-at-half-scale": (
        "src/pss/steering/latent_map.py",
        "return a @ self._vk + eps @ self._vp",
        "return a @ self._vk + 0.5 * eps @ self._vp",
        [
            "tests/steering/test_probe_basis.py::test_latent_map_noise_is_the_prior_and_keeps_z_on_the_controlled_directions"
        ],
    ),
    "workers-get-each-others-chunks": (
        "src/pss/steering/latent_env.py",
        "obs, reward, term, trunc, info = self.env.step(chunk_np)",
        "obs, reward, term, trunc, info = self.env.step(chunk_np[::-1].copy())",
        [
            "tests/steering/test_latent_env.py::test_worker_i_executes_the_decode_of_its_own_observation_and_noise"
        ],
    ),
    "evaluation-counts-the-first-episodes-to-finish": (
        "src/pss/experiments/evaluate.py",
        "        while (done < quota).any():\n",
        "        while len(lengths) < episodes:\n            quota[:] = episodes\n",
        ["tests/experiments/test_evaluate.py::test_exact_counts_with_a_quota_per_worker"],
    ),
    "probe-without-perturbation": (
        "src/pss/steering/probe.py",
        "eye = torch.eye(d, device=gen.device) * delta",
        "eye = torch.eye(d, device=gen.device) * 0.0",
        ["tests/test_cli_probe.py::test_probe_cli_finds_a_known_subspace"],
    ),
    "statistics-from-zero": (
        "src/pss/data/normalization.py",
        "            hi = np.full(a.shape[1], -np.inf)",
        "            hi = np.zeros(a.shape[1])",
        [
            "tests/data/test_robomimic_hdf5.py::test_conversion_keeps_every_demo_and_its_statistics_come_from_the_file"
        ],
    ),
    "convert-uses-the-mask-by-default": (
        "src/pss/data/robomimic_hdf5.py",
        "    use_mask: bool = False",
        "    use_mask: bool = True",
        [
            "tests/data/test_robomimic_hdf5.py::test_conversion_keeps_every_demo_and_its_statistics_come_from_the_file"
        ],
    ),
    "demos-do-not-resume": (
        "src/pss/scripted/collect.py",
        "    if not log_path.exists():\n        return []\n    try:",
        "    if True:\n        return []\n    try:",
        ["tests/data/test_demos.py::test_demos_killed_midway_resume_to_the_uninterrupted_result"],
    ),
    "operators-quota-off-by-one": (
        "src/pss/scripted/collect.py",
        "return {op.name: base + (1 if i < extra else 0) for i, op in enumerate(ops)}",
        "return {op.name: base + (1 if i <= extra else 0) for i, op in enumerate(ops)}",
        ["tests/data/test_demos.py::test_pss_demos_meets_every_operators_quota"],
    ),
    "final-window-ignores-the-horizon": (
        "src/pss/utils/stats.py",
        "r = [x for s, x in zip(steps, r, strict=True) if s <= horizon]",
        "r = [x for s, x in zip(steps, r, strict=True)]",
        ["tests/experiments/test_metrics.py::test_final_window_mean_with_a_reporting_horizon"],
    ),
    "stable-80-at-the-first-checkpoint-of-the-run": (
        "src/pss/utils/stats.py",
        "        if count == run:\n            return int(s)",
        "        if count == 1:\n            return int(s)",
        [
            "tests/experiments/test_metrics.py::test_stable_80_is_the_third_checkpoint_of_the_first_run_of_three"
        ],
    ),
    "late-std-floor-instead-of-ceil": (
        "src/pss/utils/stats.py",
        'k = math.ceil(fraction * n - 1e-9) if rounding == "ceil"',
        'k = math.floor(fraction * n + 1e-9) if rounding == "ceil"',
        [
            "tests/experiments/test_metrics.py::test_late_variability_is_the_population_std_of_the_final_20_percent"
        ],
    ),
    "regressions-count-the-crossing-itself": (
        "src/pss/utils/stats.py",
        "return sum(1 for y in r[i + 1 :] if y < threshold)",
        "return sum(1 for y in r[i:] if y <= threshold)",
        [
            "tests/experiments/test_metrics.py::test_post_threshold_regressions_count_drops_after_the_first_crossing"
        ],
    ),
    "checkpoints-loaded-with-pickle": (
        "src/pss/utils/checkpoint.py",
        "obj = torch.load(path, map_location=map_location, weights_only=True)",
        "obj = torch.load(path, map_location=map_location, weights_only=False)",
        [
            "tests/test_cli_checkpoints.py::test_bad_checkpoints_give_one_line",
            "tests/experiments/test_runner.py::test_a_run_checkpoint_with_pickled_code_is_refused",
        ],
    ),
    "abort-keeps-the-partial-episode": (
        "src/pss/robot/state_machine.py",
        "            return  # the partial episode never reaches the replay; another episode replaces it",
        "            outcome = Outcome.FAILURE",
        ["tests/robot/test_session.py::test_an_abort_during_execute_leaves_nothing_in_replay"],
    ),
    "ready-without-waiting-for-the-learner": (
        "src/pss/robot/state_machine.py",
        "        th.join(timeout=max(0.0, self.cfg.barrier_timeout_s - (time.perf_counter() - t_real0)))",
        "        th.join(timeout=0.0)",
        [
            "tests/robot/test_session.py::test_reset_time_learning_swaps_the_updated_actor_in_at_ready",
            "tests/robot/test_session.py::test_a_learner_slower_than_the_barrier_holds_the_robot",
        ],
    ),
    "aggregation-is-a-plain-mean": (
        "src/pss/robot/aggregation.py",
        "    return np.exp(temperature * cos)",
        "    return np.ones_like(cos)",
        ["tests/robot/test_deploy.py::test_weights_favour_predictions_that_agree_with_the_newest"],
    ),
    "late-points-are-executed": (
        "src/pss/robot/aggregation.py",
        "            if n < current_step:\n                passed += 1",
        "            if False:\n                passed += 1",
        [
            "tests/robot/test_deploy.py::test_late_points_are_dropped_and_fractional_times_interpolated",
            "tests/robot/test_deploy.py::test_an_inference_spike_beyond_the_chunk_holds_and_drops_the_late_chunk",
        ],
    ),
    "chunks-from-before-the-reset-execute": (
        "src/pss/robot/aggregation.py",
        "        if epoch != self.epoch:",
        "        if False:",
        ["tests/robot/test_deploy.py::test_chunks_from_before_a_reset_never_execute"],
    ),
    "replay-stores-w-instead-of-z": (
        "src/pss/robot/state_machine.py",
        "            blocks.append(Block(ob.state, z, reward, nxt.state, n))",
        "            blocks.append(Block(ob.state, w[: len(z)].cpu().numpy(), reward, nxt.state, n))",
        [
            "tests/robot/test_session.py::test_phases_come_in_the_papers_order_and_blocks_take_their_time"
        ],
    ),
    "sweep-redoes-finished-runs": (
        "src/pss/experiments/sweep.py",
        '    todo = [rid for rid in ids if board.s[rid]["state"] != "done"]',
        "    todo = list(ids)",
        [
            "tests/experiments/test_sweep.py::test_a_killed_sweep_resumes_without_redoing_finished_runs"
        ],
    ),
    "report-counts-reused-copies": (
        "src/pss/experiments/report/runs.py",
        "    return dedupe(runs), missing",
        "    return runs, missing",
        ["tests/experiments/test_report.py::test_a_reused_copy_does_not_count_as_another_seed"],
    ),
    "pretrain-refusal-keeps-its-writes": (
        "src/pss/generators/pretrain.py",
        "            return _pretrain(cfg, ds, gcfg, device, out, changes.commit)",
        "            changes.commit()\n            return _pretrain(cfg, ds, gcfg, device, out, changes.commit)",
        [
            "tests/generators/test_pretrain.py::test_a_refused_resume_changes_nothing_and_operational_fields_may_change"
        ],
    ),
    "pretrain-without-the-lock": (
        "src/pss/generators/pretrain.py",
        "        lock = RunLock(out)  # one writer at a time, as for a training run",
        "        lock = type('NoLock', (), {'release': lambda self: None})()",
        ["tests/generators/test_pretrain.py::test_a_second_writer_is_refused_by_the_folders_lock"],
    ),
    "wire-accepts-object-arrays": (
        "src/pss/remote/wire.py",
        "    if dt.kind not in _KINDS:\n        what = ",
        "    if False:\n        what = ",
        [
            "tests/robot/test_server.py::test_the_wire_tags_arrays_refuses_objects_and_never_unpickles"
        ],
    ),
    "old-sweep-fields-clash": (
        "src/pss/experiments/sweep.py",
        '"train": current_form(r["train"]),\n        }\n        for r in defn["runs"]',
        '"train": r["train"],\n        } if False else r\n        for r in defn["runs"]',
        [
            "tests/experiments/test_sweep.py::test_unknown_sweep_and_conflicting_definitions_give_one_line"
        ],
    ),
    "resume-ignores-new-defaults": (
        "src/pss/learning/run_folder.py",
        "current_form(a), current_form(b), TrainConfig",
        "a, b, TrainConfig",
        [
            "tests/experiments/test_sweep.py::test_a_run_begun_before_a_field_existed_resumes_and_is_reused"
        ],
    ),
    "sweep-definition-ignores-new-defaults": (
        "src/pss/experiments/sweep.py",
        '"train": current_form(r["train"]),',
        '"train": r["train"],',
        [
            "tests/experiments/test_sweep.py::test_a_run_begun_before_a_field_existed_resumes_and_is_reused"
        ],
    ),
    "sweep-compares-the-overrides": (
        "src/pss/experiments/sweep.py",
        '**{k: v for k, v in r.items() if k != "overrides"},',
        "**r,",
        ["tests/experiments/test_committed_sweeps.py"],
    ),
    "target-entropy-per-dim-ignored": (
        "src/pss/rl/sac.py",
        "return float(cfg.target_entropy_per_dim) * act_dim",
        "return float(-act_dim)",
        ["tests/rl/test_sac.py::test_target_entropy_per_dimension_scales_with_the_actor_width"],
    ),
    "encoder-concatenates-in-dict-order": (
        "src/pss/rl/encoders.py",
        "return torch.cat([obs[n] for n in self.names], dim=-1)",
        "return torch.cat(list(obs.values()), dim=-1)",
        ["tests/test_observation.py", "tests/test_named_features.py"],
    ),
    "vector-part-in-dict-order": (
        "src/pss/observation.py",
        'parts = [obs[n] for n, f in self.items() if f.kind == "vector"]',
        "parts = [obs[n] for n in sorted(obs)]",
        ["tests/test_observation.py", "tests/test_user_envs.py"],
    ),
    "replay-state-members-renamed": (
        "src/pss/rl/replay.py",
        "        if self.spec.is_state:\n            return {STATE: which}\n",
        "",
        ["tests/test_run_before_specs.py", "tests/test_observation.py"],
    ),
    "ensemble-layernorm-shares-member-0s-affine": (
        "src/pss/rl/networks.py",
        "ws = self.weight.view(n, self.dim).unbind(0)",
        "ws = self.weight.view(n, self.dim)[:1].expand(n, self.dim).unbind(0)",
        [
            "tests/rl/test_sac.py::test_ensemble_layernorm_is_one_layernorm_per_member_with_its_own_affine"
        ],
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
            [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *tests],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=600,
        )
    except subprocess.TimeoutExpired:
        r = subprocess.CompletedProcess([], 1, "tests hung (timeout 600 s)", "")
    finally:
        f.write_text(src)
    tail = r.stdout.strip().splitlines()[-1] if r.stdout.strip() else ""
    verdict = ("caught: " if r.returncode != 0 else "MISSED: ") + tail.strip("= ")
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
