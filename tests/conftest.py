"""The test files in the order the two workers should take them: longest first.

`make test` runs ``pytest -n 2 --dist loadfile --no-loadscope-reorder``: each worker takes
the next whole file when it is almost done with its last, in collection order. Without the
order below, pytest-xdist hands out the files with the most tests first; the class test
(three tests, about 70 s) then came last and one core sat idle for a minute at the end. The
seconds are each file's share of a run with its plans recomputed on the 2-core machine
(benchmarks/RESULTS.md, "The test suite"); a file not named here counts as a second a
test. They set the order only: a stale figure costs balance, never a result.
"""

import collections

SECONDS = {
    "tests/test_app.py": 104,
    "tests/test_screenshots.py": 87,
    "tests/test_cli.py": 84,
    "tests/test_loop.py": 71,
    "tests/test_load.py": 70,
    "tests/test_sweep.py": 50,
    "tests/test_calibration.py": 39,
    "tests/test_cell.py": 30,
    "tests/test_determinism.py": 26,
    "tests/test_error_map.py": 19,
    "tests/test_cli_properties.py": 18,
    "tests/test_program.py": 17,
    "tests/test_inspection_report.py": 16,
    "tests/test_uncertainty.py": 16,
    "tests/test_setups.py": 12,
    "tests/test_server.py": 11,
    "tests/test_external_scans.py": 10,
    "tests/test_table1.py": 9,
    "tests/test_scanner.py": 9,
    "tests/test_turntable.py": 8,
    "tests/test_planner_scale.py": 7,
    "tests/test_layers.py": 6,
    "tests/test_unmeasured.py": 5,
    "tests/test_calibration_app.py": 5,
    "tests/test_controller.py": 3,
    "tests/test_robot.py": 2,
    "tests/test_initial.py": 2,
    "tests/test_properties.py": 2,
    "tests/test_part.py": 1,
    "tests/test_memory.py": 1,
    "tests/test_samples.py": 1,
    "tests/test_reflectance.py": 0,
    "tests/test_settings.py": 0,
    "tests/test_constraints.py": 0,
}


def pytest_collection_modifyitems(session, config, items):
    count = collections.Counter(item.path for item in items)
    weight = {path: SECONDS.get(path.relative_to(config.rootpath).as_posix(), n)
              for path, n in count.items()}
    items.sort(key=lambda item: -weight[item.path])  # stable: a file's order kept
