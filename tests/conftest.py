"""The suite's order: the longest test files first.

``make test`` runs two workers that take whole files (``--dist loadfile``) in the order
pytest collects them, alphabetical by default, which left the screenshots (the longest
file) and the sweeps to start last and one worker running alone at the end. Longest first,
the two workers finish together. The seconds are each file's on one of two busy workers
(benchmarks/RESULTS.md, "The test suite"); a file not listed runs after these, in its
collected order.
"""

from pathlib import Path

LONGEST_FIRST = ("test_screenshots.py", "test_sweep.py", "test_uncertainty.py",  # 116, 86, 67 s
                 "test_loop.py", "test_load.py", "test_cli.py", "test_app.py",  # 62, 56, 56, 47
                 "test_calibration.py", "test_cli_properties.py", "test_error_map.py",
                 "test_server.py", "test_program.py", "test_cell.py")


def pytest_collection_modifyitems(session, config, items):
    rank = {name: k for k, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(Path(str(item.fspath)).name, len(rank)))
