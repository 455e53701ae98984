"""Run order: the slowest file first, so under `pytest -n 2 --dist loadfile` the other worker takes the rest
beside it (the Kinetix pipeline file alone is most of the suite's time on 2 cores)."""
SLOW_FIRST = ("test_kinetix_pipeline.py", "test_e2e_testbed.py")


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(SLOW_FIRST)}
    items.sort(key=lambda it: rank.get(it.path.name, len(SLOW_FIRST)))  # stable: file order kept otherwise
