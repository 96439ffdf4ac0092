"""The test files in the order the two workers should take them: longest first.

`make test` runs ``pytest -n 2 --dist loadfile --no-loadscope-reorder``: each worker takes
the next whole file when it is almost done with its last, in collection order. Without the
order below, pytest-xdist hands out the files with the most tests first; the class test
(three tests, 80-100 s) then came last and one core sat idle for a minute at the end. The
seconds are each file's share of a cold run (plans recomputed) on the 2-core machine
(benchmarks/RESULTS.md); a file not named here counts as a second a test. They set the
order only: a stale figure costs balance, never a result.
"""

import collections

SECONDS = {
    "tests/test_screenshots.py": 175,
    "tests/test_app.py": 137,
    "tests/test_loop.py": 106,
    "tests/test_sweep.py": 105,
    "tests/test_load.py": 97,
    "tests/test_cli.py": 79,
    "tests/test_uncertainty.py": 78,
    "tests/test_error_map.py": 47,
    "tests/test_calibration.py": 44,
    "tests/test_cli_properties.py": 35,
    "tests/test_program.py": 28,
    "tests/test_server.py": 24,
    "tests/test_cell.py": 20,
    "tests/test_calibration_app.py": 17,
    "tests/test_planner_scale.py": 15,
    "tests/test_scanner.py": 14,
    "tests/test_layers.py": 8,
    "tests/test_initial.py": 5,
    "tests/test_robot.py": 5,
    "tests/test_memory.py": 3,
    "tests/test_properties.py": 2,
    "tests/test_part.py": 1,
}


def pytest_collection_modifyitems(session, config, items):
    count = collections.Counter(item.path for item in items)
    weight = {path: SECONDS.get(path.relative_to(config.rootpath).as_posix(), n)
              for path, n in count.items()}
    items.sort(key=lambda item: -weight[item.path])  # stable: a file's order kept
