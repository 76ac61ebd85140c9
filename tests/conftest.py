"""Test-session settings: the slow tests marked (:data:`SLOW`), and the longest tests start first, so that the parallel workers
(pytest-xdist, ``scripts/test``) finish together instead of one of them running a long test at
the end (durations measured with ``--durations``; the order changes nothing else)."""

import pytest

#: Tests of 15 s or more on a 2-core machine, longest first.
LONGEST = (
    "test_every_built_in_scheme_has_a_feasible_tuning",
    "test_page_code_runs",
    "test_reproduce_quick_writes_report",
    "test_docs_site",
    "test_notebook_runs_and_prints_what_direct_calls_give",
    "test_killed_sweep_resumes",
    "test_two_sweeps_at_once_into_one_directory",
    "test_rig_study_quick_and_the_committed_recommendation",
    "test_margins_are_the_same_on_every_blas_kernel",
    "test_tune_pid_afc_lowers_the_objective_and_simulate_agrees",
    "test_compare_report_and_rows",
    "test_planted_library_in_a_shared_cache_never_runs",
    "test_derive_model_check_detects_stale",
    "test_example_controller_in_every_command",
    "test_jerk_torque_rate_form_equals_third_derivative",
    "test_one_cache_serves_every_isa_setting",
    "test_new_components_reach_sweep_columns_and_margins",
)


#: Tests kept out of the inner loop (``pytest -m 'not slow'``, the default of a bare ``pytest``),
#: by module: those of 3.5 s or more in a run of the whole suite with ``--durations``, each
#: module keeping its cheapest test at least. ``scripts/test`` (CI) runs them all.
SLOW = {
    "test_docs": ("test_docs_site",),
    "test_docs_code": ("test_page_code_runs",),
    "test_design": ("test_rig_pulse_rejection_within_the_bounds",),
    "test_docstrings": ("test_api_examples_run",),
    "test_notebook": ("test_notebook_runs_and_prints_what_direct_calls_give",),
    "test_analysis": (
        "test_cli_margins_json",
        "test_gain_margins_are_stability_boundaries",
        "test_margins_are_the_same_on_every_blas_kernel",
        "test_margins_cli_for_every_paper_scheme",
        "test_margins_command_runs_as_a_process",
        "test_margins_match_own_crossover_search",
        "test_margins_of_pid_and_pid_afc_unchanged",
        "test_two_axis_disk_margin",
    ),
    "test_baselines": (
        "test_baselines_run_and_settle",
        "test_margins_reports_the_lqr_design",
        "test_rls_inertia_estimate_converges_to_the_true_effective_inertia",
    ),
    "test_cli": (
        "test_bad_input_exits_2",
        "test_disturbance_file",
        "test_diverged_run_reported_with_time",
        "test_simulate_json_matches_api",
        "test_simulate_plot_and_csv",
    ),
    "test_closed_loop": (
        "test_afc_schemes_settle_and_pid_does_not",
        "test_disturbance_signals_match_paper_definitions",
        "test_fixed_step_metrics_match_variable_step",
        "test_jerk_torque_rate_form_equals_third_derivative",
        "test_online_metrics_match_offline_reference",
    ),
    "test_compare": (
        "test_compare_refuses_bad_input",
        "test_compare_report_and_rows",
        "test_equal_effort_tuning_held_out_set_and_the_score",
        "test_report_tables_use_one_angle_unit_and_unsettled_runs_are_no_time",
    ),
    "test_rt": (
        "test_sil_command_lockstep_10_s_equals_simulate",
    ),
    "test_compiled_run": (
        "test_compiled_run_logs_what_the_vm_logs_on_the_rig",
        "test_first_run_imports_no_sympy_and_loads_the_analysis_beside_the_build",
    ),
    "test_components": (
        "test_api_one_liner_from_a_fresh_process",
        "test_broken_plugin_disturbance_or_metric_one_line",
        "test_broken_user_file_one_line_exit_2",
        "test_example_controller_compiled_equals_vm",
        "test_example_controller_in_every_command",
        "test_metric_with_infinite_accumulator_is_not_divergence",
        "test_new_components_in_process_compiled_equals_vm",
        "test_new_components_reach_simulate_and_list_params",
        "test_new_components_reach_sweep_columns_and_margins",
        "test_scheme_file_parameters_settable_without_plugin",
        "test_scheme_name_and_signal_clashes_refused",
    ),
    "test_export": (
        "test_exported_controller_matches_simulate_on_the_rig",
        "test_exported_controller_without_rig_and_command_torque",
        "test_exported_model_based_controllers_with_their_filters_and_the_io_delay",
    ),
    "test_fuzz": (
        "test_compare_one_scheme_without_draws_end_to_end",
        "test_fuzz_every_key_with_eight_hostile_values",
        "test_fuzz_mutated_logs_never_exit_3",
        "test_sweep_directory_problems_are_one_line",
    ),
    "test_fuzzy": (
        "test_st_table_vs_direct_inference_off_grid",
    ),
    "test_ident_trust": (
        "test_an_estimate_at_its_bound_is_a_failure_and_writes_no_configuration",
        "test_delay_recovered_jointly_and_the_residuals_then_pass",
    ),
    "test_ident": (
        "test_cli_identify",
        "test_excite_identify_replay_compare_loop",
        "test_recovery_of_deadzone_and_coulomb_friction",
        "test_recovery_within_3_percent_and_3_se",
        "test_start_on_the_stop",
    ),
    "test_isa": (
        "test_one_cache_serves_every_isa_setting",
    ),
    "test_lanes": (
        "test_lane_loops_against_casadi_c_and_vm",
    ),
    "test_limits": (
        "test_compare_work_counts_the_runs_it_makes",
    ),
    "test_logs": (
        "test_simulate_out_csv_reads_as_the_run_to_the_printed_digits",
    ),
    "test_model": (
        "test_derive_model_check_detects_stale",
        "test_derive_model_check_passes_on_committed_files",
    ),
    "test_mpc": (
        "test_constraint_study_mpc_keeps_the_range_a_same_bandwidth_pid_leaves",
        "test_square_with_pulses_within_voltage_limits_and_offset_free",
        "test_unconstrained_mpc_equals_the_typed_mpc_and_its_margins_python_controls",
    ),
    "test_outdirs": (
        "test_broken_controller_does_not_claim_out",
        "test_full_disk_is_one_line_and_resumes",
        "test_tune_force_writes",
    ),
    "test_paper_config": (
        "test_config_paper_reproduces_the_report_cells",
        "test_zero_delay_afc_jerk_below_pid_at_50_hz",
    ),
    "test_references": (
        "test_a_schedule_survives_the_configuration_file",
        "test_a_sweep_over_reference_parameters_equals_single_runs",
        "test_a_users_generator_in_one_file",
        "test_every_kind_equal_in_the_vm_the_generated_c_and_the_lanes",
        "test_the_file_reference_is_interpolated_and_checked",
        "test_the_recorded_configuration_replays_the_run_bit_for_bit",
    ),
    "test_rls": (
        "test_rls_estimate_on_the_rig_for_every_inertia",
    ),
    "test_reproduce": (
        "test_reproduce_quick_writes_report",
    ),
    "test_rig": (
        "test_rig_cli_reports_chatter_saturation_and_warns_without_a_filter",
        "test_rig_report_cells_are_what_simulate_gives",
        "test_rig_study_quick_and_the_committed_recommendation",
        "test_schemes_figure_plots_the_table",
        "test_verdict_table_covers_every_lag_and_threshold",
    ),
    "test_schedule": (
        "test_margins_at_every_trim_and_its_poles",
    ),
    "test_smc": (
        "test_margins_are_those_of_the_law_inside_the_layer",
        "test_super_twisting_lanes_against_the_vm",
    ),
    "test_sweep": (
        "test_bench_quick_json",
        "test_cluster_bench_script_finds_the_tables_equal",
        "test_compiled_equals_vm",
        "test_concurrent_builds_share_one_cache",
        "test_dask_cluster_equals_local",
        "test_killed_sweep_resumes",
        "test_sweep_bad_input_exits_2",
        "test_sweep_mismatch_exits_2_and_keeps_results",
        "test_sweep_toml_and_plot",
        "test_sweep_toml_type_errors_exit_2",
    ),
    "test_timing": (
        "test_sweep_axes_of_the_delay_and_the_jitter_equal_simulate",
        "test_timing_study_quick_writes_its_report_and_each_cell_is_two_runs",
    ),
    "test_tracking": (
        "test_compiled_loop_agrees_with_the_vm_on_the_tracking_metrics",
        "test_sine_delay_and_amplitude_ratio_against_a_least_squares_fit",
    ),
    "test_trust": (
        "test_cache_with_an_ancestor_others_can_write_falls_back_once_and_reuses_it",
        "test_chattering_run_carries_warnings_naming_it",
        "test_damaged_cache_entry_heals",
        "test_dask_cluster_that_loses_its_last_worker_stops",
        "test_disturbance_file_reads_what_out_writes",
        "test_failing_compiler_falls_back_to_the_vm",
        "test_foreign_directory_is_left_alone",
        "test_format_change_is_named",
        "test_planted_library_in_a_shared_cache_never_runs",
        "test_read_only_cache_on_the_command_line_runs",
        "test_refused_input_exits_2_without_traceback",
        "test_resume_recomputes_what_fails_verification",
        "test_tampered_entry_in_a_private_cache_is_rebuilt",
        "test_two_sweeps_at_once_into_one_directory",
    ),
    "test_tune": (
        "test_a_search_that_meets_no_constraint_fails_and_writes_no_result",
        "test_every_built_in_scheme_has_a_feasible_tuning",
        "test_objective_and_cli_refusals",
        "test_tune_pid_afc_lowers_the_objective_and_simulate_agrees",
        "test_tuned_file_bound_and_hint_for_a_controller_file",
    ),
    "test_robustness": (
        "test_margin_spread_nominal_and_three_draws_by_independent_computation",
    ),
    "test_whole": (
        "test_single_file_follows_the_directory_rule",
    ),
    "test_viz": (
        "test_animate_gif_frames_size_and_motion",
        "test_margins_bode_phase_about_its_reference_and_crossovers_marked",
    ),
}


@pytest.hookimpl(tryfirst=True)  # before the -m selection reads the marks
def pytest_collection_modifyitems(session, config, items):
    for item in items:
        module = item.module.__name__.rpartition(".")[2] if item.module else ""
        if getattr(item, "originalname", item.name) in SLOW.get(module, ()):
            item.add_marker(pytest.mark.slow)
    rank = {name: i for i, name in enumerate(LONGEST)}
    items.sort(key=lambda item: rank.get(getattr(item, "originalname", item.name), len(rank)))
