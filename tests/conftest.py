"""Test-session settings: the longest tests start first, so that the parallel workers
(pytest-xdist, ``scripts/test``) finish together instead of one of them running a long test at
the end (durations measured with ``--durations``; the order changes nothing else)."""

#: Tests of 15 s or more on a 2-core machine, longest first.
LONGEST = (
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


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(LONGEST)}
    items.sort(key=lambda item: rank.get(getattr(item, "originalname", item.name), len(rank)))
